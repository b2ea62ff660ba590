# Evaluate the base alone, the alternative alone and Multi-CALF on the same episodes (default: shipped TD3 base, PPO alternative).
env:
  name: Hopper-v5              # Gymnasium id, or "mock" for the package's MockEnv (no MuJoCo)
  seed: 0                      # seed of the batched eval env: every policy sees the same initial states
  max_episode_steps: 1000      # episode horizon (StepCounter truncation)
  num_envs: 30                 # episodes per policy = sub-envs of one batched env (one episode each)
  batch_mode: vector           # vector (one process, fastest; equal to serial bit for bit) | serial | parallel
  goal_box: null               # [[center], [half_widths]] of a goal box on the observation: adds goal rates (null: none)
agents:
  base: shipped:hopper-v5/td3.pt       # the base: a TD3/PPO checkpoint, an SB3 model .zip, controller:NAME, or shipped:FILE
  alt: shipped:hopper-v5/ppo.pt        # the alternative, the same kinds (relative paths: to the folder you launch from)
  base_value: null             # a controller's value file (scripts/fit_value.py); null: fitted here on its returns
  alt_value: null              # the same for a controller as the alternative
  value_gamma: 0.99            # discount of a value fitted here: the base critic's (TD3: 0.99)
  value_rounds: 4              # rollouts of env.num_envs episodes for a value fitted here
  base_reduce: min             # twin-critic reduction (TD3, SB3 TD3/SAC) for V(s) = Q(s, pi(s)): min | mean | max
  swap: false                  # exchange the roles: agents.alt acts as the base, agents.base as the alternative
cache:
  dir: null                    # folder where single-policy episodes are kept and reused across jobs (null: none; relative: to the launch folder)
multicalf:
  p_relax: 0.8                 # rho_0 of the geometric schedule rho_t = p_relax * decay**t
  decay: 0.99                  # lambda of that schedule, in [0, 1)
  budget: null                 # expected base actions per episode; when set, decay = 1 - p_relax / budget (overrides decay)
  nu: 0.01                     # threshold for updating the best-seen values v†
  improvement: relative        # relative | paper (see docs: concepts)
  monotone_guard: false        # Theorem 2's condition: rho = 0 where V_b(s) < V_b(S_0)
  coins: generator             # seed: counter-based coins keyed by (seed, first observation, step) | generator: a torch.Generator seeded with seed
  seed: 0                      # the coins' seed (see coins)
  goal_lock: false             # the alternative acts inside env.goal_box, where no best-seen value is updated
  comparator: null             # null: improvement's comparison | calf: the CALF wrapper's (Multi-CALF's mode of it)
  acceptance: and              # and: the critic's acceptance and the coin | or: either (the CALF wrapper's published rule)
  value_clip: null             # upper bound on the base critic's value (the CALF wrapper's 0; null: none)
stats:
  bootstrap_resamples: 10_000  # resamples of the percentile bootstrap CI of the mean return
  level: 0.95                  # confidence level
  seed: 0                      # bootstrap seed
output:
  dir: null                    # where tables and figures go (null: the Hydra run folder)
  figures: true                # write PNG figures
  progress_bar: true           # tqdm bar over each policy's steps
policies: [base, alt, multicalf]  # which of the three to evaluate (sweeps only need multicalf)
num_threads: 1                 # torch intra-op threads
hydra:
  run:
    dir: outputs/evaluate/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/evaluate/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}
  job:
    chdir: false
