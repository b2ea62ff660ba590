# Check Theorems 1-2 and Corollary 1 on observed runs: the linear system with bounded noise (closed-form bounds).
task: linear                   # linear | pendulum
pendulum:
  num_envs: 256                # Pendulum-v1 episodes (Gymnasium's own start distribution)
  horizon: 400                 # steps per episode (Gymnasium's 200-step limit is lifted)
  seed: 0                      # env seed
  goal_center: [1.0, 0.0, 0.0] # goal box centre in observation space (upright, at rest)
  goal_half_widths: [0.05, 0.05, 0.3]  # goal box half-widths
  value: shipped:pendulum-v1/energy_value.pt  # the energy controller's fitted value (scripts/fit_value.py)
  bases: [td3, bad]            # bases combined with the energy controller: td3 (shipped, trained) | bad (stress case)
  td3: shipped:pendulum-v1/td3.pt  # the TD3 base (scripts/train_td3.py env.name=Pendulum-v1, see its SHA256SUMS)
  td3_reduce: min              # how the TD3 twin critics are combined into the base critic: min | mean | max
  base_gain: 2.0               # torque of the bad base, which pumps energy away from upright
env:
  num_envs: 1000               # episodes (one per sub-env of the batched env)
  horizon: 800                 # steps per episode
  seed: 0                      # seed of the initial states and the noise
  dt: 0.1                      # double-integrator time step
  w_max: 0.002                 # noise bound |w|_inf
  x0_max: 1.0                  # initial states uniform in [-x0_max, x0_max]^2
  goal_radius: 0.1             # goal set G = {|x| <= goal_radius}
  u_max: 1000.0                # action clip (large: keeps the closed-form bounds exact)
  r: 0.1                       # control cost weight R = r I (LQR design and reward)
base:
  target: [1.0, 0.0]           # the base steers to this wrong point; its critic is -(x-c)'P(x-c) around it
multicalf:
  p_relax: 0.8                 # rho_0 of rho_t = p_relax * decay**t
  decay: 0.99                  # lambda
  nu: 0.01                     # threshold for updating v†
  improvement: relative        # relative | paper
  coins: generator             # seed: counter-based coins keyed by (seed, V_b(S_0), step) | generator: a torch.Generator seeded with seed
  seed: 0                      # the coins' seed (see coins)
check:
  d_star: 0.02                 # reaching-time target distance d*
  level: 0.95                  # Clopper-Pearson confidence level
  multiples: 40                # Corollary 1 is checked at t * tau_f for t = 1..multiples
output:
  dir: null                    # report folder (null: the Hydra run folder)
  figures: true                # write PNG figures
hydra:
  run:
    dir: outputs/verify_guarantees/${now:%Y-%m-%d_%H-%M-%S}
  job:
    chdir: false
