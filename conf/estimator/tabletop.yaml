# @package _global_
# `ngmodel pose` (the default): the object rests on the table (z = 0) in view of a known camera.
# Starts: each of the object's resting orientations at every 15 degrees of yaw, standing on the table;
# the objective adds the table term (its lowest point on the table) and the silhouette term (its surface
# inside the rays of the observed points); every estimate is snapped to the nearest resting orientation.
estimator: tabletop
snap_to_rest: true
pose:
  init: rest
  table_weight: 1.0
  silhouette_weight: 1.0
