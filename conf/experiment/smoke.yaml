# @package _global_
# Seconds, for tests: a tiny decoder, two epochs.
experiment: smoke
model:
  layers: 3
  width: 64
  dropout_layers: 0
  skip: []
  dropout_impl: fast
latent:
  dim: 16
data:
  samples: 512
  scenes_per_batch: 4
loss:
  triplets: 16
  # deviations from the paper (docs/training.md, "Deviations"):
  triplet_weight: 0.1
  margin_scale: null  # 1 / sqrt(P)
  prior_weight: 1.0e-8  # DeepSDF's
  clamp: target_side
trainer:
  max_epochs: 2
  checkpoint_every: 1
  log_every_n_steps: 1
  progress: false
diagnose:
  queries: 5000
