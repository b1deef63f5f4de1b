# @package _global_
# The paper's published settings, exactly (for a GPU: trainer=gpu or ddp). Paper appendix B: the
# 12 x 512 decoder with BatchNorm and dropout 0.2 after every layer (model=paper), latent 128 with
# sigma 0.01, weights 1.0 on the object SDF, the hand SDF and the triplet loss, delta 0.05 with
# DeepSDF's clamp, 20,000 samples per scene, 2,000 epochs, the raw L2 contact-map margin, and the
# prior (1 / sigma^2) sum ||z||^2 beside a loss summed over a scene's M = 20,000 samples: weight 1 / M
# on our per-sample mean. Authors' code: lr 5e-4 (decoder) and 1e-3 (codes), x0.5 every 500 epochs,
# 16 scenes per step. These are the base settings (ngmodel/module.py, model.py); this experiment
# only sets the schedule. docs/training.md lists every experiment's deviations from them.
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
