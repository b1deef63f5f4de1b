# One GPU; bf16 autocast where the GPU computes bf16 natively (Ampere and later), else fp32.
accelerator: gpu
devices: 1
strategy: auto
precision: auto  # force with trainer.precision=bf16-mixed or 32-true
progress_every: 25  # each refresh reads the logged values back from the GPU
