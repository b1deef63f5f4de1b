# Allegro right hand, 16 DoF (example-robot-data 6.0.0 files, BSD)
defaults:
  - schema
  - _self_

name: allegro
surface_points: 2048
seed: 0
