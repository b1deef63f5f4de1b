# `ngmodel pose checkpoint=RUN_OR_CKPT`: 6D pose from single-view clouds, baseline vs with contact, and the pick test.
# Every setting: ngmodel/downstream.py PoseRunConf (pick.* in ngdata/pick.py PickSettings, pose.* in ngmodel/pose.py PoseConf).
defaults:
  - pose_schema
  - estimator: tabletop  # or grid (the paper's search): conf/estimator/
  - _self_

checkpoint: outputs/train/demo/cracker_box
out: null  # default: <run folder>/eval, beside the evaluation report

hydra:
  run:
    dir: outputs/eval/logs/${now:%Y%m%d-%H%M%S}
  output_subdir: null
  job:
    chdir: false
