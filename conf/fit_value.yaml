# Fit a controller's value function by Monte-Carlo regression (here: the energy swing-up on Pendulum-v1).
env:
  name: Pendulum-v1            # Gymnasium id
  controller: energy_swing_up  # the controller whose value is fitted: energy_swing_up | cartpole_swing_up
  seed: 0                      # seed of the rollout envs
  num_envs: 64                 # episodes collected in parallel
  max_episode_steps: 200       # episode length (Pendulum-v1's TimeLimit)
  rounds: 8                    # rollout rounds (episodes = num_envs * rounds)
loss:
  gamma: 0.99                  # discount of the Monte-Carlo returns
optim:
  lr: 1.0e-3                   # Adam learning rate
  epochs: 100                  # passes over the data
  batch_size: 1024             # regression minibatch
  num_threads: 1               # torch intra-op threads
network:
  hidden_sizes: [64, 64]       # value MLP widths
  activation: tanh             # relu | tanh | elu
checkpoint:
  path: checkpoints/pendulum-v1/energy_value.pt  # output file (relative to the repository root)
hydra:
  run:
    dir: outputs/fit_value/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
