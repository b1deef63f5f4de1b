# @package _global_
# No experiment preset: the base settings (the paper's: 2,000 epochs, 20,000 samples per scene,
# 16 scenes per step, the paper's loss weights, clamp and prior; the default store path).
experiment: none
