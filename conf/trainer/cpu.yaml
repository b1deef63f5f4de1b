# One CPU process; bf16 autocast where the CPU computes bf16 natively (AMX makes bf16 matmul ~10x fp32;
# without AMX or AVX512-BF16 PyTorch emulates it, many times slower than fp32, and fp32 is used).
accelerator: cpu
devices: 1
strategy: auto
precision: auto  # bf16-mixed where the CPU computes bf16 natively (AMX, AVX512-BF16), else 32-true
