# @package _global_
# The demo dataset (`ngdata build preset=demo`): minutes on this machine's two cores.
experiment: demo
dataset: outputs/demo/dataset/dataset.zarr
model:
  layers: 8
  width: 256
  dropout_impl: fast
  object_net: separate  # the object SDF from its own MLP of xyz (docs/training.md, "Deviations")
data:
  samples: 2048
  scenes_per_batch: 8
  far_share: 0.25
loss:
  # deviations from the paper (docs/training.md, "Deviations"):
  triplet_weight: 0.1
  margin_scale: null  # 1 / sqrt(P)
  prior_weight: 1.0e-8  # DeepSDF's
  clamp: target_side
optim:
  lr_codes: 1.0e-2  # 10x the paper's: with 1e-3 the hand output never turned negative inside a hand
  step_epochs: 60
trainer:
  max_epochs: 100
  checkpoint_every: 50
  log_every_n_steps: 5
