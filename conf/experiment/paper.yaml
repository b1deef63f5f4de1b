# @package _global_
# The paper's settings (for a GPU: trainer=gpu or ddp): 2,000 epochs, 20,000 samples per scene,
# 16 scenes per step, lr x0.5 every 500 epochs.
experiment: paper
dataset: outputs/datasets/paper/dataset.zarr
data:
  samples: 20000
  scenes_per_batch: 16
optim:
  step_epochs: 500
trainer:
  max_epochs: 2000
  checkpoint_every: 100
