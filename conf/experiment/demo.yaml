# @package _global_
# The demo dataset (`ngdata build preset=demo`): minutes on this machine's two cores.
experiment: demo
dataset: outputs/demo/dataset/dataset.zarr
model:
  layers: 8
  width: 256
data:
  samples: 4096
  scenes_per_batch: 8
optim:
  step_epochs: 150
trainer:
  max_epochs: 300
  checkpoint_every: 50
