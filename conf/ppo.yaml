# PPO on a Gymnasium MuJoCo task with TorchRL's ClipPPOLoss + GAE (defaults follow TorchRL's sota ppo_mujoco recipe).
env:
  name: Hopper-v5              # Gymnasium id
  seed: 42                     # seeds torch, numpy and the envs
  max_episode_steps: 1000      # truncation horizon
  bookkeeping: false           # StepCounter/InitTracker/RewardSum on the training env (off: same data, ~200 us/step less)
  num_envs: 1                  # sub-envs collected from in parallel (one batched env)
  batch_mode: serial           # serial | parallel
  normalize_observation: true  # normalise observations during training (the statistics are frozen into the checkpoint)
  normalizer: policy           # policy: RunningObservationNormalizer in the policy | env: VecNorm on the env (one process)
  vecnorm_decay: 0.99999       # running-statistics decay (either normalizer)
  vecnorm_eps: 1.0e-2          # variance floor (either normalizer)
  obs_clip: 10.0               # clip of the normalised observation
collector:
  total_frames: 1_000_000      # env frames to train for
  frames_per_batch: 2048       # frames per collector batch (one PPO rollout; split evenly over the workers)
  workers: 2                   # 1: one Collector | N > 1: MultiSyncCollector of N single-env processes (normalizer=policy)
  device: null                 # collector device (null: CPU)
  compile_policy: true         # compile the collection policy (compile_settings(); needs gcc, ~10 s per worker)
loss:
  gamma: 0.99                  # discount
  gae_lambda: 0.95             # GAE lambda
  clip_epsilon: 0.2            # PPO ratio clip
  critic_coeff: 0.25           # weight of the value loss
  entropy_coeff: 0.0           # weight of the entropy bonus
  loss_critic_type: l2         # value regression loss
  ppo_epochs: 10               # passes over each rollout
  mini_batch_size: 64          # minibatch size
constraint:
  enabled: false               # PPO-Lagrangian: P(episode ends outside the goal box) <= epsilon (PPOLagrangianLearner)
  epsilon: 0.05                # the budget on that probability
  goal_center: []              # goal box centre on the observation (the terminal cost is 1 outside it)
  goal_half_widths: []         # goal box half-widths (strictly inside)
  multiplier_lr: 0.1           # projected gradient ascent step on lambda, once per batch
  multiplier_max: 1.0e4        # lambda's upper bound
  cost_gae_lambda: 0.95        # the cost GAE's lambda (its gamma is 1: no discount, no bootstrap at any episode end)
optim:
  lr: 3.0e-4                   # Adam learning rate (actor and critic)
  adam_eps: 1.0e-5             # Adam epsilon
  anneal_lr: true              # linear decay of the learning rate to 0 over training
  max_grad_norm: 0.5           # gradient-norm clip (null: off)
  num_threads: 1               # torch intra-op threads
  fused: false                 # fused Adam kernel (same update up to float rounding); off until a full PPO run with it
  compile_update: true         # torch.compile the gradient step (PPOUpdate; 2.7-3.5x faster step; ~17 s to compile)
network:
  hidden_sizes: [64, 64]       # actor and critic MLP widths
  activation: tanh             # relu | tanh | elu
logger:
  backend: csv                 # csv | tensorboard | wandb | '' (off)
  exp_name: ppo_${env.name}    # experiment folder name under the run folder
  eval_interval: 50_000        # deterministic evaluation every N frames (and at the end)
  eval_episodes: 5             # episodes per evaluation (one per eval sub-env)
  progress_bar: true           # tqdm bar with frames/s and the latest eval return
  wandb_kwargs: {}             # passed to TorchRL's WandbLogger (e.g. {project: my-project}) when backend=wandb
checkpoint:
  path: ppo.pt                 # checkpoint file (relative paths: inside the run folder)
  interval: 100_000            # write every N frames (and at the end); 0: only at the end
  resume: null                 # checkpoint to continue from (relative: to the launch folder); logs continue beside it
  snapshot_interval: 0         # also write a weights-only snapshot every N frames (0: off)
  snapshot_start: 0            # first snapshot point (frames); later ones every snapshot_interval
  snapshot_dir: snapshots      # snapshot folder (relative paths: inside the run folder)
hydra:
  run:
    dir: outputs/ppo/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
