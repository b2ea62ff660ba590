"""Cost of SimulatorCritic on Hopper-v5: simulated steps per second at batch 30, H = 20 and 100, against env steps.

Run: ``python benchmarks/bench_simulator_critic.py [--threads 1] [--num-envs 30] [--rounds 3]``.

In one process, interleaved in rounds, median per variant. Baselines: Gymnasium's Hopper-v5 stepped by hand
(``gymnasium.make(...).unwrapped.step``, what the critic calls per simulated step, a fixed action), and the
batched env the critic values (``make_gym_env("Hopper-v5", num_envs=30, simulator_state=True)``, the TD3
actor acting, ``step_and_maybe_reset``; env steps/s = 30 x vector steps/s). The critic rows value the
TD3 and PPO actors (deterministic) from 30 states the TD3 actor reached after 30 steps, where no episode
ends within the horizon, so each call simulates exactly 30 x H steps; the policy runs once per simulated
step on the batch of 30. Columns: simulated (or env) steps per second, their ratio to each baseline, and
seconds per critic call (one Multi-CALF decision with simulator critics for both policies costs two calls).
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.modules.simulator_critic import SimulatorCritic


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--num-envs", type=int, default=30)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--env-steps", type=int, default=100, help="vector steps of the batched env per round")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    n = args.num_envs
    td3, _ = load_td3("checkpoints/hopper-v5/td3.pt")
    ppo, _ = load_ppo("checkpoints/hopper-v5/ppo.pt")
    raw = gym.make("Hopper-v5").unwrapped
    raw.reset(seed=0)
    action = np.zeros(3, dtype=np.float32)
    env = make_gym_env("Hopper-v5", num_envs=n, seed=0, simulator_state=True)
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        start = env.reset()
        for _ in range(30):
            start = env.step_mdp(env.step(td3(start)))
        state = {"td": start.clone()}

        def gymnasium_steps() -> int:
            for _ in range(args.env_steps * n):
                _, _, terminated, _, _ = raw.step(action)
                if terminated:
                    raw.reset()
            return args.env_steps * n

        def env_steps() -> int:
            td = state["td"]
            for _ in range(args.env_steps):
                _, td = env.step_and_maybe_reset(td3(td))
            state["td"] = td
            return args.env_steps * n

        variants = {"gymnasium Hopper-v5 step (one env)": gymnasium_steps, f"make_gym_env, {n} envs, TD3": env_steps}
        for name, actor in (("TD3", td3), ("PPO", ppo)):
            for horizon in (20, 100):
                critic = SimulatorCritic(actor, "Hopper-v5", horizon=horizon, gamma=0.99)
                steps = critic.simulate(start)["steps"]
                if int(steps.sum()) != n * horizon:
                    raise RuntimeError(f"an episode ended within the horizon ({name}, H={horizon}); pick other states")

                def call(critic=critic, horizon=horizon) -> int:
                    critic(start.clone())
                    return n * horizon

                variants[f"SimulatorCritic, {name}, batch {n}, H={horizon}"] = call
        for fn in variants.values():
            fn()
        rates: dict[str, list[float]] = {k: [] for k in variants}
        seconds: dict[str, list[float]] = {k: [] for k in variants}
        for _ in range(args.rounds):
            for name, fn in variants.items():
                t0 = time.perf_counter()
                count = fn()
                elapsed = time.perf_counter() - t0
                rates[name].append(count / elapsed)
                seconds[name].append(elapsed)
    med = {k: statistics.median(v) for k, v in rates.items()}
    gym_rate, env_rate = list(med.values())[:2]
    print(f"torch {torch.__version__}, gymnasium {gym.__version__}, threads={args.threads}, rounds={args.rounds}")
    print("\n| variant | steps/s | / gymnasium step | / batched env step | s per call |\n|---|---|---|---|---|")
    for name, rate in med.items():
        per_call = f"{statistics.median(seconds[name]):.2f}" if name.startswith("SimulatorCritic") else ""
        print(f"| {name} | {rate:.0f} | {rate / gym_rate:.2f}x | {rate / env_rate:.2f}x | {per_call} |")


if __name__ == "__main__":
    main()
