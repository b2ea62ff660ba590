# The Pendulum control task's fallback value (docs/results/control_tasks.md): the energy swing-up's, gamma 0.98.
defaults:
  - fit_value                  # conf/fit_value.yaml's settings, overridden below
  - _self_                     # this file last
env:
  controller: energy_swing_up  # EnergySwingUpController, the task's published fallback
loss:
  gamma: 0.98                  # the base PPO's discount (the published one)
checkpoint:
  path: checkpoints/fallback_values/pendulum_energy_swing_up_value.pt  # output file (relative to the launch folder: run from the repository root)
