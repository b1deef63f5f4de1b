# @package _global_
# One object at the paper's dataset size (5 hands x 50 training grasps) with the paper's decoder,
# in about 55-70 minutes on a 2-core CPU with AMX (bf16, fast dropout, ~22k training points/s; without
# native bf16 see cpu_fp32): fewer samples per scene per epoch than the paper's 20,000, more epochs.
experiment: cpu
dataset: outputs/datasets/paper/dataset.zarr
model:
  dropout_impl: fast  # CPU masks ~50x cheaper than nn.Dropout's; p 0.2 -> 0.199
  object_net: separate  # the object SDF from its own MLP of xyz (docs/training.md, "Deviations")
data:
  samples: 2048
  scenes_per_batch: 16
  # deviation (docs/training.md, "Deviations"): a quarter of each scene's samples from free space,
  # outside both surfaces by 0.05; the paper's draw leaves the hand's zero level set unconstrained
  # away from the surfaces, and the hands come out as blobs (docs/notes/2026-12-25-learned-half-dv16.md, "The hand channel")
  far_share: 0.25
loss:
  # deviations from the paper (docs/training.md, "Deviations"):
  triplet_weight: 0.1
  margin_scale: null  # 1 / sqrt(P)
  prior_weight: 1.0e-8  # DeepSDF's
  clamp: target_side
optim:
  # 10x the paper's: each code gets one update per epoch, and 160 epochs are few. Neither 1e-2 nor
  # 3e-2 gets the hands right on every object (docs/results.md): at 1e-2 the mustard bottle's and a
  # first pudding-box run's hand output never turned negative; at 3e-2 (the pudding box) the hand
  # was predicted inside almost everywhere around the object. Watch inside/hand.
  lr_codes: 1.0e-2
  step_epochs: 64
trainer:
  max_epochs: 160
  checkpoint_every: 25
