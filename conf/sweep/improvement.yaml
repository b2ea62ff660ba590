# @package _global_
# "relative" vs the paper's printed ratio: python scripts/evaluate.py -m +sweep=improvement
defaults:
  - override /hydra/launcher: local
policies: [multicalf]           # evaluate Multi-CALF only
output:
  progress_bar: false          # parallel jobs' bars would interleave on one console
hydra:
  sweeper:
    params:
      multicalf.improvement: relative,paper
      multicalf.nu: 0.001,0.01,0.1
