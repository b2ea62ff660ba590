env:
  name: torchrl_multicalf/ContaminatedZoneAUV-v0
  seed: 0
  max_episode_steps: 1500
  bookkeeping: false
  num_envs: 1
  batch_mode: serial
collector:
  total_frames: 2000000
  init_random_frames: 25000
  frames_per_batch: 1000
  device: null
loss:
  gamma: 0.99
  loss_function: l2
  policy_noise: 0.2
  noise_clip: 0.5
  policy_update_delay: 2
  target_update_polyak: 0.995
  exploration_noise: 0.1
  deactivate_vmap: true
optim:
  lr: 0.0003
  adam_eps: 0.0001
  batch_size: 256
  utd_ratio: 1.0
  buffer_size: 1000000
  num_threads: 1
  fused: true
  compile_update: critic
network:
  hidden_sizes:
  - 256
  - 256
  activation: relu
logger:
  backend: csv
  exp_name: td3_${env.name}
  eval_interval: 50000
  eval_episodes: 5
  progress_bar: false
  wandb_kwargs: {}
checkpoint:
  path: td3.pt
  interval: 50000
  resume: studies/held_out_tasks/training/auv/td3.pt
  snapshot_interval: 10000
  snapshot_start: 0
  snapshot_dir: snapshots
  save_buffer: true
