# SLURM via Hydra's submitit launcher: pip install 'neuralgrasps[slurm]', then
#   ngdata build -m hydra/launcher=slurm 'objects=[cracker_box],[soup_can]' 'out=outputs/datasets/paper-${objects.0}'
# Set partition / account for your cluster on the command line (hydra.launcher.partition=...).
defaults:
  - submitit_slurm

timeout_min: 180
cpus_per_task: 8
mem_gb: 16
nodes: 1
tasks_per_node: 1
