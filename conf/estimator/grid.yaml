# @package _global_
# `ngmodel pose estimator=grid`: the paper's search. Starts from a 45-degree yaw / pitch / roll grid,
# the object SDF term alone; the estimates keep their tilt (then rest_on_table sets their height).
estimator: grid
snap_to_rest: false
pose:
  init: grid
  table_weight: 0.0
  silhouette_weight: 0.0
