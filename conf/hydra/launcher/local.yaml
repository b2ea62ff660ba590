# Local default for sweeps: Hydra's joblib launcher, one job per core of this machine.
defaults:
  - joblib
n_jobs: 2                       # parallel jobs
