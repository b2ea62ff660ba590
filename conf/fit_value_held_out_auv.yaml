# The held-out auv task's fallback value (docs/results/held_out_tasks.md, registered): ContaminatedZoneAUVController's, gamma 0.99.
defaults:
  - fit_value                  # conf/fit_value.yaml's settings, overridden below
  - _self_                     # this file last
env:
  name: torchrl_multicalf/ContaminatedZoneAUV-v0  # Gymnasium id (registered by torchrl_multicalf.envs)
  controller: contaminated_zone_auv  # the task's published fallback
  max_episode_steps: 1500      # the task's horizon
loss:
  gamma: 0.99                  # TD3's discount (the base critic's), as registered
checkpoint:
  path: checkpoints/fallback_values/contaminated_zone_auv_value.pt  # output file (relative to the launch folder: run from the repository root)
