"""Cost of one env step: Gymnasium's Hopper-v5 against TorchRL's wrapper of it, bare and with our transforms.

Run: ``python benchmarks/bench_env_step.py [--threads 1] [--steps 1000] [--rounds 5]``.

Random actions, 1 env, side by side in this process, interleaved in rounds; the median microseconds per step and
the ratio to Gymnasium's. Variants: ``gymnasium.make("Hopper-v5")`` stepped and reset by hand (what SB3's
``DummyVecEnv`` does per env, less its bookkeeping); TorchRL's ``GymEnv("Hopper-v5")`` through
``step_and_maybe_reset`` (what a collector calls per step), then with the transforms added one by one up to
``make_gym_env("Hopper-v5")``'s four, which every script here uses (``DoubleToFloat``, ``StepCounter``,
``InitTracker``, ``RewardSum``); last ``make_gym_env("Hopper-v5", bookkeeping=False)``, PPO's training env since
``env.bookkeeping=false`` (the float32 cast and the time limit inside Gymnasium, no TorchRL transform). The
difference is the per-step price of TorchRL's env API on this CPU, which PPO's collection pays 2,048 times per batch.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import DoubleToFloat, GymEnv, StepCounter, TransformedEnv

from torchrl_multicalf.envs import make_gym_env


def gymnasium_steps(steps: int, env, rng) -> None:
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, size=3))
        if terminated or truncated:
            env.reset()


def torchrl_steps(steps: int, env, state: dict) -> None:
    td = state["td"]
    for _ in range(steps):
        td = env.rand_action(td)
        _, td = env.step_and_maybe_reset(td)
    state["td"] = td


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--steps", type=int, default=1000, help="steps per variant per round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    raw = gym.make("Hopper-v5")
    raw.reset(seed=0)
    rng = np.random.default_rng(0)
    envs = {
        "TorchRL GymEnv, step_and_maybe_reset": GymEnv("Hopper-v5"),
        "+ DoubleToFloat": TransformedEnv(GymEnv("Hopper-v5"), DoubleToFloat()),
        "+ DoubleToFloat, StepCounter": TransformedEnv(GymEnv("Hopper-v5"), DoubleToFloat()),
        "make_gym_env (the four transforms)": make_gym_env("Hopper-v5"),
        "make_gym_env(bookkeeping=False)": make_gym_env("Hopper-v5", bookkeeping=False),
    }
    envs["+ DoubleToFloat, StepCounter"].append_transform(StepCounter(max_steps=1000))
    variants = {"gymnasium.make (step, reset at episode ends)": lambda: gymnasium_steps(args.steps, raw, rng)}
    for name, env in envs.items():
        env.set_seed(0)
        state = {"td": env.reset()}
        variants[name] = lambda env=env, state=state: torchrl_steps(args.steps, env, state)
    for fn in variants.values():
        fn()
    times: dict[str, list[float]] = {k: [] for k in variants}
    for _ in range(args.rounds):
        for name, fn in variants.items():
            t0 = time.perf_counter()
            fn()
            times[name].append((time.perf_counter() - t0) / args.steps * 1e6)
    med = {k: statistics.median(v) for k, v in times.items()}
    base = next(iter(med.values()))
    print(f"torch {torch.__version__}, gymnasium {gym.__version__}, threads={args.threads}")
    print(f"{args.steps} steps x {args.rounds} rounds\n\n| env step | us per step | / gymnasium |\n|---|---|---|")
    for name, us in med.items():
        print(f"| {name} | {us:.0f} | {us / base:.2f}x |")


if __name__ == "__main__":
    main()
