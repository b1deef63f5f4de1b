# @package _global_
# The demo dataset (`make demo`): the cracker box, five hands, 10 grasps each (8 train, 2 test),
# 48 views per scene and 20,000 SDF samples (a quarter of them in a shell around the hand); builds in a few minutes on two cores.
out: outputs/demo/dataset
objects: [cracker_box]
hands: [fetch, panda, barrett, allegro, human]
grasps_per_hand: 10
train_per_hand: 8
test_per_hand: 2
sampler:
  max_candidates: 3000
render:
  views: 48
  size: 112
  cloud_points: 12000
sdf:
  num_samples: 20000
  shell_fraction: 0.25  # a quarter from the hand's surface at sigma 0.06 (docs/training.md, "Deviations")
