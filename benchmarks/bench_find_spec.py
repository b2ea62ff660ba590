"""How much of a TorchRL step goes into tensordict's ``importlib.util.find_spec("pandas")`` (tensordict 0.14.3).

Run: ``python benchmarks/bench_find_spec.py [--steps 3000] [--rounds 5]``.

``TensorDict.from_any`` asks ``importlib.util.find_spec("pandas")`` on every call (outside ``torch.compile``), and
TorchRL reaches it for every output leaf of a ``TensorDictModule`` and of a ``GymEnv`` step. When pandas is not
installed that lookup scans ``sys.path`` each time. This script counts the lookups per step and measures, side by
side in one process, a Hopper-v5 rollout with the TD3 actor as shipped and with the lookup answered from a cache.
The cache is a **diagnostic only**: it is installed and removed inside this script (never by the package), to size
the cost for an upstream report.
"""

from __future__ import annotations

import argparse
import functools
import importlib.util
import statistics
import time
from pathlib import Path

import torch
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf.agents import load_td3
from torchrl_multicalf.envs import make_gym_env

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    actor, _ = load_td3(ROOT / "checkpoints/hopper-v5/td3.pt")
    env = make_gym_env("Hopper-v5", seed=0)
    original = importlib.util.find_spec
    calls = {"pandas": 0}

    def counting(name, *a, **k):
        if name == "pandas":
            calls["pandas"] += 1
        return original(name, *a, **k)

    cached = functools.lru_cache(maxsize=None)(original)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        importlib.util.find_spec = counting
        try:
            env.rollout(100, actor, break_when_any_done=False)
        finally:
            importlib.util.find_spec = original
        per_step = calls["pandas"] / 100
        rates: dict[str, list[float]] = {"as shipped": [], "lookup cached (diagnostic)": []}
        for _ in range(args.rounds):
            for name in rates:
                importlib.util.find_spec = cached if name.startswith("lookup") else original
                try:
                    t0 = time.perf_counter()
                    env.rollout(args.steps, actor, break_when_any_done=False)
                    rates[name].append(args.steps / (time.perf_counter() - t0))
                finally:
                    importlib.util.find_spec = original
    env.close()
    t0 = time.perf_counter()
    for _ in range(2000):
        original("pandas")
    lookup_us = (time.perf_counter() - t0) / 2000 * 1e6
    shipped, cached_rate = (statistics.median(v) for v in rates.values())
    print(f"torch {torch.__version__}; find_spec('pandas') calls per env step (TD3 actor rollout): {per_step:.1f}")
    print(f"one find_spec('pandas') lookup: {lookup_us:.1f} us (pandas installed: {original('pandas') is not None})")
    print(f"rollout frames/s: as shipped {shipped:.0f}, lookup cached {cached_rate:.0f} (x{cached_rate / shipped:.2f})")


if __name__ == "__main__":
    main()
