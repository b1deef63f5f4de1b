# One CPU process; bf16 autocast (AMX on this class of machine makes bf16 matmul ~10x fp32).
accelerator: cpu
devices: 1
strategy: auto
precision: bf16-mixed
