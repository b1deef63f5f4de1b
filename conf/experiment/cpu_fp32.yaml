# @package _global_
# The `cpu` experiment for CPUs without native bf16 (AVX2 only: no AMX, no AVX512-BF16), where PyTorch
# emulates bf16 and training runs in fp32. The paper decoder trains at ~6,800 points/s in fp32 on two
# such cores (`python bench/train.py --set fp32-sizes`), 3-4 hours for the `cpu` schedule; the demo's
# 8 x 256 decoder at ~31,000 points/s fits it in about an hour. Everything else as `cpu`.
defaults:
  - cpu
  - _self_
experiment: cpu_fp32
model:
  layers: 8
  width: 256
