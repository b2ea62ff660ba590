env:
  name: Hopper-v5
  seed: 1
  max_episode_steps: 1000
  num_envs: 100
  batch_mode: serial
agents:
  base: checkpoints/hopper-v5/ladder/td3_s2_00450000.pt
  alt: checkpoints/hopper-v5/ladder/ppo_s2_00700416.pt
  base_reduce: min
  swap: false
cache:
  dir: outputs/paper_like/cache
multicalf:
  p_relax: 0.8
  decay: 0.99
  budget: null
  nu: 0.01
  improvement: relative
  monotone_guard: false
  seed: 0
stats:
  bootstrap_resamples: 10000
  level: 0.95
  seed: 0
output:
  dir: null
  figures: false
policies:
- base
- alt
- multicalf
num_threads: 1
