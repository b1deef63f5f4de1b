# @package _global_
# `ngmodel pose estimator=paper`: the paper's method alone (its section 3.4). Baseline: the translation
# from the cloud's centre, the 45-degree yaw / pitch / roll grid, a random pick among the 5 best starts,
# re-run (at most pose.restarts times) until the objective is below pose.threshold; the object SDF term
# alone. With contact: the paper's hand term over all 6 degrees of freedom, unguarded. No depth-shifted
# starts, no twins or fallbacks, no snapping to resting poses, no table or silhouette terms, and the
# estimates are used as they come (not set on the table).
estimator: paper
snap_to_rest: false
rest_on_table: false
twin_fallback: false
pose:
  init: grid
  grid_deg: 45.0
  top_k: 5
  depth_shifts: [0.0]
  table_weight: 0.0
  silhouette_weight: 0.0
  twins: false
  contact_planar: false
  contact_guard: 0.0
