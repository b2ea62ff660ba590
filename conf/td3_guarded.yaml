# TD3 on Pendulum-v1 with its exploration guarded by Multi-CALF (docs/results/guarded_training.md):
# python scripts/train_td3.py --config-name td3_guarded
defaults:
  - td3                        # every other key as in conf/td3.yaml
  - _self_                     # then these
env:
  name: Pendulum-v1            # the task with a certified alternative (the energy swing-up controller)
  max_episode_steps: 200       # Gymnasium's Pendulum horizon
  bookkeeping: true            # Multi-CALF and the goal transforms read InitTracker's is_init
  seed: 0                      # seeds torch, numpy and the envs
collector:
  total_frames: 20_000         # as the shipped Pendulum TD3 (docs/results/guarantees.md)
  init_random_frames: 2_000    # before the first update (module mode: collected by the guarded policy)
  frames_per_batch: 200        # one episode per batch
optim:
  compile_update: dynamo       # the eager updates bit for bit: reproduces docs/results/guarded_training.md (critic: faster)
logger:
  eval_interval: 4_000         # the TD3 actor alone, deterministic, 5 episodes
  progress_bar: false          # plain logs
checkpoint:
  interval: 4_000              # checkpoint every N frames
  save_buffer: false           # small runs: no buffer in the checkpoint
multicalf:
  enabled: true                # guard the collector's policy
  mode: module                 # module: MultiCALFModule is the collector's policy | transform: MultiCALFTransform
  alternative: energy_swing_up # the certified alternative (Pendulum-v1)
  value: shipped:pendulum-v1/energy_value.pt  # its fitted value (scripts/fit_value.py; shipped:FILE, or a path from the launch folder)
  base_reduce: min             # the base critic: min of TD3's live twin critics at the base's action
  p_relax: 0.8                 # rho_0 of rho_t = p_relax * decay**t
  decay: 0.99                  # lambda
  nu: 0.01                     # threshold for updating v†
  coins: seed                  # seed: counter-based coins keyed by (seed, V_b(S_0), step) | generator: a torch.Generator seeded with seed
  seed: 0                      # the coins' seed (see coins)
  goal_center: [1.0, 0.0, 0.0] # goal box centre: upright at rest (observation space), for the logged goal rate
  goal_half_widths: [0.05, 0.05, 0.3]  # goal box half-widths (as in studies/guarantees/conf/verify_guarantees.yaml)
