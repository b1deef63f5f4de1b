# `ngdata sample object=<name|path> hand=<name> n=<k> seed=<s> out=<dir>`
# object= picks conf/object/<name>.yaml; any other value (a YCB id, a mesh file) is read as
# object.name_or_path (add object.unit=mm for a file in millimetres).
# Every setting of the sampler is under sampler.* and of the physics check under physics.*
# (ngdata/sampler.py SamplerSettings, ngdata/physics.py PhysicsSettings).
defaults:
  - sample_schema
  - object: cracker_box
  - hand: fetch
  - _self_

n: 60
seed: 0

hydra:
  run:
    dir: ${out}
  sweep:
    dir: outputs/grasps
    subdir: ${object_label:${object.name_or_path}}/${hand.name}
  output_subdir: .hydra/${now:%Y-%m-%d_%H-%M-%S}  # one record per run: a refused run never rewrites an earlier one
  job:
    chdir: false
