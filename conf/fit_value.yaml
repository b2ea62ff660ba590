# Fit a controller's value function by Monte-Carlo regression (here: the energy swing-up on Pendulum-v1).
env:
  name: Pendulum-v1            # Gymnasium id
  controller: energy_swing_up  # energy_swing_up | cartpole_swing_up | contaminated_zone_auv | treasure_collecting_robot
  seed: 0                      # seed of the rollout envs
  num_envs: 64                 # episodes collected in parallel
  max_episode_steps: 200       # episode length (Pendulum-v1's TimeLimit)
  rounds: 8                    # rollout rounds (episodes = num_envs * rounds)
loss:
  gamma: 0.99                  # discount of the returns: the base critic's (TD3 here: 0.99; the control tasks' SB3 PPO: 0.98)
optim:
  lr: 1.0e-3                   # Adam learning rate
  epochs: 100                  # passes over the data
  batch_size: 1024             # regression minibatch
  num_threads: 1               # torch intra-op threads
network:
  hidden_sizes: [64, 64]       # value MLP widths
  activation: tanh             # relu | tanh | elu
checkpoint:
  path: energy_value.pt        # output file (relative to the launch folder)
hydra:
  run:
    dir: outputs/fit_value/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
