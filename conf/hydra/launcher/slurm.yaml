# Slurm through submitit: python scripts/evaluate.py -m +sweep=grid hydra/launcher=slurm hydra.launcher.partition=<p>
defaults:
  - submitit_slurm
timeout_min: 60                 # wall-clock limit per job
cpus_per_task: 2                # CPU cores per job
mem_gb: 8                       # memory per job
nodes: 1                        # nodes per job
tasks_per_node: 1               # one evaluation per job
array_parallelism: 64           # jobs running at once
