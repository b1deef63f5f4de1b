# Human right hand from anny 0.6.2 (CC0 mesh data), 20 DoF
defaults:
  - schema
  - _self_

name: human
surface_points: 2048
seed: 0
