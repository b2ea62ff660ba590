# @package _global_
# The full grid: lambda (multicalf.decay) x p_relax x nu, Multi-CALF only (the single policies do not depend on it).
# python scripts/evaluate.py -m +sweep=grid
defaults:
  - override /hydra/launcher: local
policies: [multicalf]           # evaluate Multi-CALF only
output:
  progress_bar: false          # parallel jobs' bars would interleave on one console
hydra:
  sweeper:
    params:
      multicalf.decay: 0.9,0.95,0.99,0.999
      multicalf.p_relax: 0.2,0.5,0.8,1.0
      multicalf.nu: 0.001,0.01,0.1
