# One GPU, bf16 autocast.
accelerator: gpu
devices: 1
strategy: auto
precision: bf16-mixed
