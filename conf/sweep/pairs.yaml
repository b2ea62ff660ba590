# @package _global_
# The map over pairs (docs/results/when_it_pays.md, pre-registered): 7 TD3 x 5 PPO ladder snapshots chosen by frames,
# both role assignments (agents.swap), 30 episodes on the ladder's evaluation states, each snapshot's episodes alone
# run once and reused from cache.dir. Run, then aggregate:
#   python scripts/evaluate.py -m +sweep=pairs
#   python scripts/aggregate.py multirun/pairs --out docs/results/pairs
# On Slurm or Ray add hydra/launcher=slurm (or ray_cluster); give cache.dir a folder every node sees.
defaults:
  - override /hydra/launcher: local
env:
  seed: 20261214                 # the ladder's evaluation states (studies/ladder/build_ladder.py)
  num_envs: 30                   # 30 episodes per cell
cache:
  dir: outputs/pairs/cache       # single-policy episodes, shared by the cells
output:
  figures: false
  progress_bar: false          # parallel jobs' bars would interleave on one console
hydra:
  sweep:
    dir: multirun/pairs
  sweeper:
    params:
      agents.base: >-
        checkpoints/hopper-v5/ladder/td3_s1_00300000.pt,checkpoints/hopper-v5/ladder/td3_s1_00350000.pt,checkpoints/hopper-v5/ladder/td3_s1_00400000.pt,checkpoints/hopper-v5/ladder/td3_s1_00450000.pt,checkpoints/hopper-v5/ladder/td3_s1_00500000.pt,checkpoints/hopper-v5/ladder/td3_s1_00550000.pt,checkpoints/hopper-v5/ladder/td3_s1_00600000.pt
      agents.alt: >-
        checkpoints/hopper-v5/ladder/ppo_s1_00200704.pt,checkpoints/hopper-v5/ladder/ppo_s1_00401408.pt,checkpoints/hopper-v5/ladder/ppo_s1_00600064.pt,checkpoints/hopper-v5/ladder/ppo_s1_00800768.pt,checkpoints/hopper-v5/ladder/ppo_s1_01001472.pt
      agents.swap: false,true
