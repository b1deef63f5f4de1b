# Franka Panda gripper (pybullet_data, Apache-2.0)
defaults:
  - schema
  - _self_

name: panda
surface_points: 2048
seed: 0
