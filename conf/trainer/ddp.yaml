# Several GPUs of one node (devices=-1: all) or several nodes (num_nodes=...), DistributedDataParallel.
accelerator: gpu
devices: -1
strategy: ddp
precision: bf16-mixed
