# @package _global_
# One object at the paper's dataset size (5 hands x 50 training grasps) with the paper's decoder,
# in about 55 minutes on this 2-core machine when idle (bf16, fast dropout, ~22k training points/s): fewer
# samples per scene per epoch than the paper's 20,000, more epochs.
experiment: cpu
dataset: outputs/datasets/paper/dataset.zarr
data:
  samples: 2048
  scenes_per_batch: 16
optim:
  # 30x the paper's: each code gets one update per epoch, and 160 epochs are few. At 1e-2 (the cracker
  # box, soup can and mustard bottle runs) the pudding box's hand output never turned negative by
  # epoch 24 (0 % of inside-hand samples; the mustard bottle's never did); at 3e-2, 67 % by epoch 25.
  lr_codes: 3.0e-2
  step_epochs: 64
trainer:
  max_epochs: 160
  checkpoint_every: 25
