# TD3 on the linear system (double integrator) with its exploration guarded by Multi-CALF and the LQR controller
# (docs/results/guarded_training.md): python scripts/train_td3.py --config-name td3_guarded_linear
defaults:
  - td3_guarded                # the guard's keys as in conf/td3_guarded.yaml
  - _self_                     # then these
env:
  name: LinearSystem           # the native double integrator (torchrl_multicalf.envs.linear_system)
  max_episode_steps: 100       # StepCounter horizon (10 s at dt = 0.1; the LQR settles within 40 steps)
  seed: 0                      # seeds torch, numpy and the envs
  linear:                      # LinearSystemEnv settings, as in studies/guarantees/conf/verify_guarantees.yaml except u_max
    dt: 0.1                    # time step
    w_max: 0.002               # noise bound |w|_inf
    x0_max: 1.0                # initial states uniform in [-x0_max, x0_max]^2
    goal_radius: 0.1           # goal set G = {|x| <= goal_radius}
    u_max: 10.0                # action bound (TD3's tanh range; the LQR needs at most 6.1 from the initial box)
    r: 0.1                     # control cost weight (LQR design and reward)
collector:
  total_frames: 10_000         # 100 episodes
  init_random_frames: 1_000    # before the first update (module mode: collected by the guarded policy)
  frames_per_batch: 100        # one episode per batch
logger:
  eval_interval: 2_000         # the TD3 actor alone, deterministic, 5 episodes
checkpoint:
  interval: 2_000              # checkpoint every N frames
multicalf:
  alternative: lqr             # the LQR controller of env.linear and its exact value -x'Px
  value: null                  # (closed form: no fitted value)
