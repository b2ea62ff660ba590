env:
  name: Pendulum-v1
  seed: 0
  max_episode_steps: 200
  bookkeeping: false
  num_envs: 1
  batch_mode: serial
  normalize_observation: false
  normalizer: policy
  vecnorm_decay: 0.99999
  vecnorm_eps: 0.01
  obs_clip: 10.0
collector:
  total_frames: 102000
  frames_per_batch: 2048
  workers: 1
  device: null
  compile_policy: false
loss:
  gamma: 0.98
  gae_lambda: 0.95
  clip_epsilon: 0.2
  critic_coeff: 0.5
  entropy_coeff: 0.0
  loss_critic_type: l2
  ppo_epochs: 10
  mini_batch_size: 64
constraint:
  enabled: true
  epsilon: 0.05
  goal_center:
  - 1.0
  - 0.0
  - 0.0
  goal_half_widths:
  - 0.05
  - 0.05
  - 0.3
  multiplier_lr: 0.1
  multiplier_max: 10000.0
  cost_gae_lambda: 0.95
optim:
  lr: 0.001
  adam_eps: 1.0e-05
  anneal_lr: false
  max_grad_norm: 0.5
  num_threads: 1
  fused: false
  compile_update: false
network:
  hidden_sizes:
  - 64
  - 64
  activation: tanh
logger:
  backend: csv
  exp_name: ppo_lagrangian_${env.name}
  eval_interval: 10240
  eval_episodes: 5
  progress_bar: false
  wandb_kwargs: {}
checkpoint:
  path: ppo_lagrangian.pt
  interval: 20480
  resume: null
  snapshot_interval: 4096
  snapshot_start: 0
  snapshot_dir: snapshots
