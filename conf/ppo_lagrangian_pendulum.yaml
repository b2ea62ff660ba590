# PPO-Lagrangian on Pendulum-v1 as the CALF wrapper publishes it (LAGRANGIAN.md): P(episode ends outside the goal box)
# <= 0.05, a binary terminal cost, the observation with t / T, 102,000 steps. Where LAGRANGIAN.md is silent: the task's
# published PPO base's settings (lr 1e-3, gamma 0.98, 2048-step rollouts, SB3's 10 epochs of 64, vf_coef 0.5, no
# observation normalisation), and the multiplier's published step (0.1, given for TD3-Lagrangian).
defaults:
  - ppo                        # conf/ppo.yaml, overridden below
  - _self_                     # this file last
env:
  name: Pendulum-v1            # Gymnasium id
  seed: 0                      # seeds torch, numpy and the envs
  max_episode_steps: 200       # the task's horizon (T of the time fraction)
  normalize_observation: false # as the published base (SB3 without VecNormalize)
collector:
  total_frames: 102_000        # the published steps
  frames_per_batch: 2048       # one rollout
  workers: 1                   # one Collector
  compile_policy: false        # eager collection policy
loss:
  gamma: 0.98                  # the task's published PPO discount
  critic_coeff: 0.5            # SB3's vf_coef
constraint:
  enabled: true                # PPO-Lagrangian
  goal_center: [1.0, 0.0, 0.0] # the task's goal box (upright, at rest), on cos, sin, angular speed
  goal_half_widths: [0.05, 0.05, 0.3]  # its half-widths
optim:
  lr: 1.0e-3                   # the task's published PPO learning rate
  anneal_lr: false             # constant, as published for Pendulum
  compile_update: false        # eager gradient step
logger:
  exp_name: ppo_lagrangian_${env.name}  # experiment folder name under the run folder
  eval_interval: 10_240        # deterministic evaluation every N frames
checkpoint:
  path: ppo_lagrangian.pt      # checkpoint file (inside the run folder)
  interval: 20_480             # write every N frames
  snapshot_interval: 4096      # a weights-only snapshot every N frames (the stages are chosen among them)
hydra:
  run:
    dir: outputs/ppo_lagrangian_pendulum/${now:%Y-%m-%d_%H-%M-%S}
