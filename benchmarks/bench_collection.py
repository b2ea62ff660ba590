"""Collection speed of PPO's collection policy, eager against ``compile_settings()`` (``collector.compile_policy``).

Run: ``python benchmarks/bench_collection.py [--threads 1] [--frames 4096] [--rounds 5]``.

One single-env ``Collector`` on Hopper-v5 per variant, both in this process, interleaved in rounds (the median
frames/s of each is printed, and the ratio): the shipped PPO actor with its observation normalisation under
``RANDOM`` (the collectors' exploration type), called eager, and the same policy compiled by the collector with
``compile_policy=compile_settings()``, which is what ``collector.compile_policy=true`` gives each worker of
``scripts/train_ppo.py``. The first batch of each collector (which compiles) is not timed.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
from torchrl.collectors import Collector
from torchrl.envs import ExplorationType

from torchrl_multicalf import compile_settings
from torchrl_multicalf.agents.loaders import load_ppo
from torchrl_multicalf.envs import make_gym_env

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--frames", type=int, default=4096, help="frames per timed round")
    parser.add_argument("--rounds", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    actor, _ = load_ppo(ROOT / "checkpoints/hopper-v5/ppo.pt")
    batch = 1024
    collectors = {}
    for name, compile_policy in (("eager", False), ("compile_settings()", compile_settings())):
        env = make_gym_env("Hopper-v5", num_envs=1, seed=0)
        collector = Collector(
            env,
            actor,
            frames_per_batch=batch,
            total_frames=-1,
            compile_policy=compile_policy,
            exploration_type=ExplorationType.RANDOM,
        )
        collectors[name] = iter(collector)
        next(collectors[name])  # compiles
    rates: dict[str, list[float]] = {k: [] for k in collectors}
    for _ in range(args.rounds):
        for name, it in collectors.items():
            t0 = time.perf_counter()
            for _ in range(args.frames // batch):
                next(it)
            rates[name].append(args.frames // batch * batch / (time.perf_counter() - t0))
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"torch {torch.__version__}, threads={args.threads}, {args.frames} frames x {args.rounds} rounds")
    print("| collection policy | frames/s | against eager |\n|---|---|---|")
    for name, rate in med.items():
        print(f"| {name} | {rate:.0f} | {rate / med['eager']:.2f}x |")


if __name__ == "__main__":
    main()
