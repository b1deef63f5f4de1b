# @package _global_
# No experiment preset: the base settings (the paper's: 2,000 epochs, 20,000 samples per scene,
# 16 scenes per step).
experiment: none
