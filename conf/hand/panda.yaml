# Franka Panda gripper (example-robot-data 6.0.0 panda_description, Apache-2.0)
defaults:
  - schema
  - _self_

name: panda
surface_points: 2048
seed: 0
