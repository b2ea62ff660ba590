# The held-out robot task's fallback value (docs/results/held_out_tasks.md, registered): TreasureCollectingRobotController's, gamma 0.99.
defaults:
  - fit_value                  # conf/fit_value.yaml's settings, overridden below
  - _self_                     # this file last
env:
  name: torchrl_multicalf/TreasureCollectingRobot-v0  # Gymnasium id (registered by torchrl_multicalf.envs)
  controller: treasure_collecting_robot  # the task's published fallback
  max_episode_steps: 1000     # the task's horizon
loss:
  gamma: 0.99                  # TD3's discount (the base critic's), as registered
checkpoint:
  path: checkpoints/fallback_values/treasure_collecting_robot_value.pt  # output file (relative to the launch folder: run from the repository root)
