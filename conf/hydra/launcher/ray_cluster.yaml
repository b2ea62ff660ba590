# Ray (needs `pip install -e ".[ray]"`): python scripts/evaluate.py -m +sweep=grid hydra/launcher=ray_cluster
# To join a running cluster (`ray start --head ...`): add hydra.launcher.ray.init.address=auto (docs/sweeps.md).
defaults:
  - ray
ray:
  init:
    address: null               # null: start Ray locally; "auto" or ray://host:10001 for a cluster
    # hydra-ray-launcher 1.2.2 sets 75 MB here unless the key exists, and Ray refuses any value when joining a
    # running cluster ("object_store_memory must not be provided", hydra issue #2893): null lets Ray choose
    object_store_memory: null
  remote:
    num_cpus: 1                 # CPU cores per job
