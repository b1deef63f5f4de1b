# `ngdata build`: objects x hands -> one dataset store at ${out}/dataset.zarr (resumable).
# Presets: preset=paper (default: 7 objects x 5 hands x 60 grasps, 128 views, 40k SDF samples)
#          preset=demo  (one object, five hands, a few grasps; what `make demo` builds)
# Public overrides: out= objects=[...] hands=[...] grasps_per_hand= test_per_hand= train_per_hand=
#   render.views= sdf.num_samples= seed= build.workers=   (all settings: ngdata/build.py BuildPlan)
# Multirun, one store per object:
#   ngdata build -m 'objects=[cracker_box],[soup_can]' 'out=outputs/datasets/paper-${objects.0}'
#   (add hydra/launcher=joblib to run the jobs side by side, hydra/launcher=slurm on a cluster)
defaults:
  - build_schema
  - preset: paper
  - _self_

hydra:
  run:
    dir: ${out}
  sweep:
    dir: outputs/datasets/multirun
    subdir: ${hydra.job.num}
  output_subdir: .hydra/${now:%Y-%m-%d_%H-%M-%S}  # one record per run: a refused run never rewrites an earlier one
  job:
    chdir: false
