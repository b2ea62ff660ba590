# TD3 base of the held-out robot task (docs/results/held_out_tasks.md), the published settings where TD3 here has
# the knob (../shared AUV_ROBOT.md: CleanRL-style TD3, lr 3e-4, batch 256, 256-256 ReLU, learning starts 25,000):
# python scripts/train_td3.py --config-name td3_robot
defaults:
  - td3                        # every other key as in conf/td3.yaml
  - _self_                     # then these
env:
  name: torchrl_multicalf/TreasureCollectingRobot-v0   # registered by torchrl_multicalf.envs
  max_episode_steps: 1000      # the published horizon
  seed: 2                      # the published stages come from training seed 2
collector:
  total_frames: 1_000_000      # at most (the stopping rule is in docs/results/held_out_tasks.md)
  init_random_frames: 25_000   # published learning starts
loss:
  exploration_noise: 0.3141592653589793  # absolute std: the published 0.1 of the action scale pi
  policy_noise: 0.6283185307179586       # the published 0.2 of the action scale
  noise_clip: 1.5707963267948966         # the published 0.5 of the action scale
  target_update_polyak: 0.995  # tau 0.005
logger:
  eval_interval: 50_000        # 5 deterministic episodes of the training env's seeds (the stages use 100 trials)
  progress_bar: false          # plain logs (a background job)
checkpoint:
  interval: 50_000             # resumable checkpoint every N frames (with the replay buffer)
  snapshot_interval: 10_000    # weights-only snapshot every 10,000 frames, the stage candidates
