# Ray (needs `pip install -e ".[ray]"`): python scripts/evaluate.py -m +sweep=grid hydra/launcher=ray_cluster
defaults:
  - ray
ray:
  init:
    address: null               # null: start Ray locally; "auto" or ray://host:10001 for a cluster
  remote:
    num_cpus: 1                 # CPU cores per job
