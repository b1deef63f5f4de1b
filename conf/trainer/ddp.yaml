# Several GPUs of one node (devices=-1: all) or several nodes (num_nodes=...), DistributedDataParallel.
accelerator: gpu
devices: -1
strategy: ddp
precision: auto  # bf16-mixed on GPUs that support it, else 32-true
