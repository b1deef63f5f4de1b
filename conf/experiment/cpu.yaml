# @package _global_
# One object at the paper's dataset size (5 hands x 50 training grasps) with the paper's decoder,
# within ~2 hours on this 2-core machine: fewer samples per scene per epoch than the paper.
experiment: cpu
dataset: outputs/datasets/paper/dataset.zarr
data:
  samples: 4096
  scenes_per_batch: 16
optim:
  step_epochs: 150
trainer:
  max_epochs: 400
  checkpoint_every: 25
