env:
  name: torchrl_multicalf/CartPoleSwingUp-v0
  seed: 0
  max_episode_steps: 1000
  bookkeeping: false
  num_envs: 1
  batch_mode: serial
  normalize_observation: false
  normalizer: policy
  vecnorm_decay: 0.99999
  vecnorm_eps: 0.01
  obs_clip: 10.0
collector:
  total_frames: 300000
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
  - 0.0
  - 0.0
  - 1.0
  - 0.0
  - 0.0
  goal_half_widths:
  - 0.3
  - 0.3
  - 0.05
  - 0.05
  - 0.05
  multiplier_lr: 0.1
  multiplier_max: 10000.0
  cost_gae_lambda: 0.95
optim:
  lr: 0.001
  adam_eps: 1.0e-05
  anneal_lr: true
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
  exp_name: ppo_lagrangian_cartpole
  eval_interval: 30720
  eval_episodes: 5
  progress_bar: false
  wandb_kwargs: {}
checkpoint:
  path: ppo_lagrangian.pt
  interval: 30720
  resume: null
  snapshot_interval: 10240
  snapshot_start: 0
  snapshot_dir: snapshots
