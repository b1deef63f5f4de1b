# `ngmodel transfer checkpoint=RUN_OR_CKPT`: grasp transfer between hands (all test grasps, or one query: source=HAND:INDEX target=HAND).
# Every setting: ngmodel/downstream.py TransferConf (pick.* in ngdata/pick.py PickSettings).
defaults:
  - transfer_schema
  - _self_

checkpoint: outputs/train/demo/cracker_box
out: null  # default: <run folder>/eval, beside the evaluation report

hydra:
  run:
    dir: outputs/eval/logs/${now:%Y%m%d-%H%M%S}
  output_subdir: null
  job:
    chdir: false
