# @package _global_
# One object at the paper's dataset size (5 hands x 50 training grasps) with the paper's decoder,
# in about 75 minutes on this 2-core machine when idle (bf16, fast dropout, ~22k training points/s): fewer
# samples per scene per epoch than the paper's 20,000, more epochs.
experiment: cpu
dataset: outputs/datasets/paper/dataset.zarr
data:
  samples: 2048
  scenes_per_batch: 16
optim:
  step_epochs: 80
trainer:
  max_epochs: 200
  checkpoint_every: 25
