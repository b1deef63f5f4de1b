# `ngmodel train dataset=PATH object=NAME`: the auto-decoder on one object of a dataset store.
# Groups: model=paper|authors  trainer=cpu|gpu|ddp  experiment=none|smoke|demo|cpu|cpu_fp32|paper
# Every setting: ngmodel/train.py TrainConf (data.*, latent.*, loss.*, optim.*, trainer.*).
# Multirun over objects, side by side: ngmodel train -m object=cracker_box,soup_can hydra/launcher=joblib
defaults:
  - train_schema
  - object: cracker_box
  - model: paper
  - trainer: cpu
  - _self_
  - experiment: none  # after _self_: an experiment overrides the values below

dataset: outputs/datasets/paper/dataset.zarr
out: outputs/train/${experiment}/${object_label:${object.name_or_path}}

hydra:
  run:
    dir: ${out}
  sweep:
    dir: outputs/train/${experiment}/multirun
    subdir: ${object_label:${object.name_or_path}}
  output_subdir: .hydra
  job:
    chdir: false
