# The cart-pole control task's fallback value (docs/results/control_tasks.md): CartPoleSwingUpController's, gamma 0.98.
defaults:
  - fit_value                  # conf/fit_value.yaml's settings, overridden below
  - _self_                     # this file last
env:
  name: torchrl_multicalf/CartPoleSwingUp-v0  # Gymnasium id (registered by torchrl_multicalf.envs)
  controller: cartpole_swing_up  # CartPoleSwingUpController, the task's published fallback
  max_episode_steps: 1000      # the task's horizon
loss:
  gamma: 0.98                  # the base PPO's discount (the published one)
checkpoint:
  path: checkpoints/fallback_values/cartpole_swing_up_value.pt  # output file (relative to the launch folder: run from the repository root)
