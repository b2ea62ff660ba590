# TD3 on a Gymnasium MuJoCo task with TorchRL's TD3Loss (defaults follow TorchRL's sota td3 recipe).
env:
  name: Hopper-v5              # Gymnasium id
  seed: 42                     # seeds torch, numpy and the envs
  max_episode_steps: 1000      # truncation horizon
  bookkeeping: false           # StepCounter/InitTracker/RewardSum on the training env (off: same data; guarded: true)
  num_envs: 1                  # sub-envs collected from in parallel (one batched env)
  batch_mode: serial           # serial | parallel (SerialEnv is faster on a 2-core machine)
collector:
  total_frames: 1_000_000      # env frames to train for
  init_random_frames: 25_000   # uniform random actions before the first update
  frames_per_batch: 1000       # frames per collector batch
  device: null                 # collector device (null: CPU)
loss:
  gamma: 0.99                  # discount
  loss_function: l2            # critic regression loss
  policy_noise: 0.2            # target policy smoothing noise
  noise_clip: 0.5              # clip of that noise
  policy_update_delay: 2       # actor and target update every N critic updates
  target_update_polyak: 0.995  # SoftUpdate eps (tau = 1 - eps)
  exploration_noise: 0.1       # std of Gaussian exploration noise
  deactivate_vmap: true        # TD3Loss evaluates the twin critics in a loop, not vmap (same values; speed within 3%)
optim:
  lr: 3.0e-4                   # Adam learning rate (actor and critic)
  adam_eps: 1.0e-4             # Adam epsilon
  batch_size: 256              # replay minibatch size
  utd_ratio: 1.0               # gradient updates per collected frame
  buffer_size: 1_000_000       # replay capacity
  num_threads: 1               # torch intra-op threads
  fused: true                  # fused Adam kernel: the same update up to float rounding, 6-16% off an update here
  compile_update: critic       # TD3Update: critic (inductor critic step, eager RNG; needs gcc) | dynamo (eager kernels, bit for bit) | true | false
network:
  hidden_sizes: [256, 256]     # actor and critic MLP widths
  activation: relu             # relu | tanh | elu
logger:
  backend: csv                 # csv | tensorboard | wandb | '' (off)
  exp_name: td3_${env.name}    # experiment folder name under the run folder
  eval_interval: 25_000        # deterministic evaluation every N frames (and at the end)
  eval_episodes: 5             # episodes per evaluation (one per eval sub-env)
  progress_bar: true           # tqdm bar with frames/s and the latest eval return
  wandb_kwargs: {}             # passed to TorchRL's WandbLogger (e.g. {project: my-project}) when backend=wandb
checkpoint:
  path: td3.pt                 # checkpoint file (relative paths: inside the run folder)
  interval: 50_000             # write every N frames (and at the end); 0: only at the end
  resume: null                 # checkpoint to continue from (relative: to the launch folder); logs continue beside it
  snapshot_interval: 0         # also write a weights-only snapshot every N frames (0: off)
  snapshot_start: 0            # first snapshot point (frames); later ones every snapshot_interval
  snapshot_dir: snapshots      # snapshot folder (relative paths: inside the run folder)
  save_buffer: true            # also store the replay buffer inside the checkpoint (exact resume; no pickle)
hydra:
  run:
    dir: outputs/td3/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
