# `ngmodel eval checkpoint=RUN_OR_CKPT`: infer latents of the held-out grasps, Chamfer (paper and
# surface protocols) and retrieval tables beside the paper's, figures, report.md / index.html.
# Every setting: ngmodel/evaluate.py EvalConf (infer.*, chamfer.*, ks, figures, examples).
defaults:
  - eval_schema
  - _self_

checkpoint: outputs/train/demo/cracker_box
out: null  # default: <run folder>/eval

hydra:
  run:
    dir: outputs/eval/logs/${now:%Y%m%d-%H%M%S}  # Hydra log only; the report goes to out
  output_subdir: null
  job:
    chdir: false
