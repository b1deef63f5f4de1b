# Several GPUs of one node (devices=-1: all) or several nodes (num_nodes=...), DistributedDataParallel.
# data.scenes_per_batch stays the batch of one optimiser step: each process decodes a slice of it
# (ngmodel/data.py), so N GPUs take the single-GPU run's steps, each about N times faster.
accelerator: gpu
devices: -1
strategy: ddp
sync_batchnorm: true  # BatchNorm over the whole batch: the same step as on one GPU
precision: auto  # bf16-mixed on GPUs that support it, else 32-true
progress_every: 25  # each refresh reads the logged values back from the GPU
