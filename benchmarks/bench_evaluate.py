"""Evaluation against the simulator's limit: env steps per second of N Hopper-v5 envs, side by side in one process.

Rows (each as env steps/s and as a ratio to the first):

* ``gymnasium vector, zero actions``: Gymnasium's own ``SyncVectorEnv`` of N ``Hopper-v5`` envs stepped with zero
  actions (NumPy in, NumPy out): what any evaluation of N episodes costs at least here;
* ``serial: random actions``: the evaluation env before 2026-12-18 (``make_gym_env(num_envs=N,
  batch_mode="serial")``: a ``SerialEnv`` of ``GymEnv``, the standard transforms) in a TorchRL rollout with random
  actions: the TorchRL env's own cost;
* ``serial: TD3 alone``, ``PPO alone``, ``Multi-CALF``: ``scripts/evaluate.py``'s three policies (the shipped Hopper
  checkpoints, deterministic actions, the paper's setting) as that script rolls them out
  (``deterministic_rollout`` on ``make_gym_env``);
* ``vector: ...``: the same four on ``batch_mode="vector"`` (:class:`~torchrl_multicalf.envs.gym_batch_env.GymBatchEnv`,
  the evaluation env since 2026-12-18; equal to ``serial`` bit for bit).

Every row steps N envs for ``--steps`` steps (finished episodes reset), one torch thread, after one untimed warm-up
step. Run ``python benchmarks/bench_evaluate.py`` (N = 30 and 100) on an otherwise idle machine; ``--rounds R``
repeats each row R times in rounds and reports the median.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch

from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.agents.loaders import load_agent
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.evaluation.episodes import deterministic_rollout
from torchrl_multicalf.modules.options import MultiCALFOptions

ROOT = Path(__file__).resolve().parents[1]
ENV_ID = "Hopper-v5"


def gymnasium_vector(n: int, steps: int) -> float:
    envs = gym.vector.SyncVectorEnv([lambda: gym.make(ENV_ID, max_episode_steps=1000) for _ in range(n)])
    envs.reset(seed=0)
    zeros = np.zeros(envs.action_space.shape, dtype=np.float32)
    envs.step(zeros)
    start = time.perf_counter()
    for _ in range(steps):
        envs.step(zeros)
    elapsed = time.perf_counter() - start
    envs.close()
    return n * steps / elapsed


def torchrl_rollout(n: int, steps: int, policy=None, primer=None, *, batch_mode: str = "vector") -> float:
    extra = [primer] if primer is not None else []
    env = make_gym_env(ENV_ID, num_envs=n, seed=0, batch_mode=batch_mode, extra_transforms=extra)
    env.rollout(1, policy, break_when_any_done=False)
    start = time.perf_counter()
    if policy is None:
        env.rollout(steps, break_when_any_done=False)
    else:
        deterministic_rollout(env, steps, policy, progress_bar=False)
    elapsed = time.perf_counter() - start
    env.close()
    return n * steps / elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--num-envs", type=int, nargs="+", default=[30, 100])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--rounds", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(1)
    base = load_agent(ROOT / "checkpoints/hopper-v5/td3.pt", env_id=ENV_ID)
    alt = load_agent(ROOT / "checkpoints/hopper-v5/ppo.pt", env_id=ENV_ID)
    paper = {"p_relax": 0.8, "decay": 0.99, "nu": 0.01, "coins": "generator", "seed": 0}  # conf/evaluate.yaml's
    options = MultiCALFOptions.from_mapping(paper)
    print(f"torch {torch.__version__}, gymnasium {gym.__version__}, one thread, {args.steps} steps per row")
    for n in args.num_envs:
        rows = {"gymnasium vector, zero actions": lambda n=n: gymnasium_vector(n, args.steps)}
        for mode in ("serial", "vector"):

            def multicalf(n=n, mode=mode) -> float:
                policy = MultiCALFModule(*base, *alt, options=options)
                return torchrl_rollout(n, args.steps, policy, policy.make_tensordict_primer(), batch_mode=mode)

            rows[f"{mode}: random actions"] = lambda n=n, mode=mode: torchrl_rollout(n, args.steps, batch_mode=mode)
            rows[f"{mode}: TD3 alone"] = lambda n=n, mode=mode: torchrl_rollout(n, args.steps, base[0], batch_mode=mode)
            rows[f"{mode}: PPO alone"] = lambda n=n, mode=mode: torchrl_rollout(n, args.steps, alt[0], batch_mode=mode)
            rows[f"{mode}: Multi-CALF"] = multicalf
        rates: dict[str, list[float]] = {name: [] for name in rows}
        for r in range(args.rounds):
            order = list(rows) if r % 2 == 0 else list(reversed(rows))
            for name in order:
                rates[name].append(rows[name]())
        medians = {name: statistics.median(v) for name, v in rates.items()}
        limit = medians["gymnasium vector, zero actions"]
        print(f"\nN = {n}")
        for name, rate in medians.items():
            print(f"  {name:32s} {rate:9.0f} env steps/s  {rate / limit:5.2f}x")


if __name__ == "__main__":
    main()
