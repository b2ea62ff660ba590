# TD3 base of the held-out AUV task (docs/results/held_out_tasks.md), the published settings where TD3 here has
# the knob (../shared AUV_ROBOT.md: CleanRL-style TD3, lr 3e-4, batch 256, 256-256 ReLU, learning starts 25,000):
# python scripts/train_td3.py --config-name td3_auv
defaults:
  - td3                        # every other key as in conf/td3.yaml
  - _self_                     # then these
env:
  name: torchrl_multicalf/ContaminatedZoneAUV-v0   # registered by torchrl_multicalf.envs
  max_episode_steps: 1500      # the published horizon
  seed: 0                      # the published stages come from training seed 0
collector:
  total_frames: 2_000_000      # at most (the stopping rule is in docs/results/held_out_tasks.md)
  init_random_frames: 25_000   # published learning starts
loss:
  exploration_noise: 0.1       # absolute std; published 0.1 of the action scale: F_long's scale is 1, F_lat's 0.5
  policy_noise: 0.2            # absolute, as exploration_noise
  noise_clip: 0.5              # absolute, as exploration_noise
  target_update_polyak: 0.995  # tau 0.005
logger:
  eval_interval: 50_000        # 5 deterministic episodes of the training env's seeds (the stages use 100 trials)
  progress_bar: false          # plain logs (a background job)
checkpoint:
  interval: 50_000             # resumable checkpoint every N frames (with the replay buffer)
  snapshot_interval: 10_000    # weights-only snapshot every 10,000 frames, the stage candidates
