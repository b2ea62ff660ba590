# @package _global_
# lambda x p_relax at the configured nu (multicalf.nu): python scripts/evaluate.py -m +sweep=lambda_p_relax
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
