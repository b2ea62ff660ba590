env:
  name: Hopper-v5
  seed: 1
  max_episode_steps: 1000
  num_envs: 1
  batch_mode: serial
  normalize_observation: true
  vecnorm_decay: 0.99999
  vecnorm_eps: 0.01
  obs_clip: 10.0
collector:
  total_frames: 1000000
  frames_per_batch: 2048
  device: null
loss:
  gamma: 0.99
  gae_lambda: 0.95
  clip_epsilon: 0.2
  critic_coeff: 0.25
  entropy_coeff: 0.0
  loss_critic_type: l2
  ppo_epochs: 10
  mini_batch_size: 64
optim:
  lr: 0.0003
  adam_eps: 1.0e-05
  anneal_lr: true
  max_grad_norm: 0.5
  num_threads: 1
network:
  hidden_sizes:
  - 64
  - 64
  activation: tanh
logger:
  backend: csv
  exp_name: ppo_${env.name}
  eval_interval: 50000
  eval_episodes: 5
  progress_bar: false
checkpoint:
  path: ppo.pt
  interval: 100000
  resume: null
  snapshot_interval: 100000
  snapshot_start: 0
  snapshot_dir: snapshots
