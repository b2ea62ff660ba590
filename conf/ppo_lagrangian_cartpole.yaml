# PPO-Lagrangian on the cart-pole swing-up as the CALF wrapper publishes it (LAGRANGIAN.md): P(episode ends outside the
# goal box) <= 0.05, a binary terminal cost, the observation with t / T, 300,000 steps at horizon 1000. Where
# LAGRANGIAN.md is silent: the task's published PPO base's settings (lr 1e-3 falling linearly, gamma 0.98, 2048-step
# rollouts, SB3's 10 epochs of 64, vf_coef 0.5, no observation normalisation), and the multiplier's published step
# (0.1, given for TD3-Lagrangian).
defaults:
  - ppo                        # conf/ppo.yaml, overridden below
  - _self_                     # this file last
env:
  name: torchrl_multicalf/CartPoleSwingUp-v0  # Gymnasium id (registered by torchrl_multicalf.envs)
  seed: 0                      # seeds torch, numpy and the envs
  max_episode_steps: 1000      # the task's horizon (T of the time fraction)
  normalize_observation: false # as the published base (SB3 without VecNormalize)
collector:
  total_frames: 300_000        # the published steps
  frames_per_batch: 2048       # one rollout
  workers: 1                   # one Collector
  compile_policy: false        # eager collection policy
loss:
  gamma: 0.98                  # the task's published PPO discount
  critic_coeff: 0.5            # SB3's vf_coef
constraint:
  enabled: true                # PPO-Lagrangian
  goal_center: [0.0, 0.0, 1.0, 0.0, 0.0]  # the task's goal box (upright, centred, at rest)
  goal_half_widths: [0.3, 0.3, 0.05, 0.05, 0.05]  # its half-widths
optim:
  lr: 1.0e-3                   # the task's published PPO learning rate, falling linearly (to 0 here; 1e-5 published)
  anneal_lr: true              # linear decay
  compile_update: false        # eager gradient step
logger:
  exp_name: ppo_lagrangian_cartpole  # experiment folder name under the run folder
  eval_interval: 30_720        # deterministic evaluation every N frames
checkpoint:
  path: ppo_lagrangian.pt      # checkpoint file (inside the run folder)
  interval: 30_720             # write every N frames
  snapshot_interval: 10_240    # a weights-only snapshot every N frames (the stages are chosen among them)
hydra:
  run:
    dir: outputs/ppo_lagrangian_cartpole/${now:%Y-%m-%d_%H-%M-%S}
