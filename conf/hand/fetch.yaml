# Fetch parallel-jaw gripper (gymnasium-robotics 1.4.2, MIT)
defaults:
  - schema
  - _self_

name: fetch
surface_points: 2048
seed: 0
