# @package _global_
# The paper's dataset: 7 YCB objects x 5 hands x 60 grasps (50 train, 5 test, 5 unused),
# 128 views per scene, 40,000 SDF samples per scene, 2,048 contact-map points.
out: outputs/datasets/paper
objects: [cracker_box, soup_can, mustard_bottle, pudding_box, gelatin_box, potted_meat_can, bleach_cleanser]
hands: [fetch, panda, barrett, allegro, human]
grasps_per_hand: 60
train_per_hand: 50
test_per_hand: 5
render:
  views: 128
sdf:
  num_samples: 40000
