"""Train the published base policy of a control task: Stable-Baselines3 PPO with a snapshot every 3,000 steps.

The configuration is the published one (:data:`studies.control_tasks.tasks.TASKS`):
``MlpPolicy``, gSDE (``sde_sample_freq=4``), gamma 0.98, ``n_steps=2048``, one env; Pendulum-v1 with
seed 6 for 102k steps at learning rate 1e-3, the cart-pole swing-up with seed 45 for 600k steps with
the learning rate annealed linearly from 1e-3 to 1e-5. Snapshots are SB3 ``.zip`` files,
``<out>/snapshots/ppo_<steps>_steps.zip``; SB3's training log goes to ``<out>/progress.csv`` and the
run's settings and wall time to ``<out>/run.json``. Snapshots are picked as stages by
``studies/control_tasks/select_stages.py``.

Run ``python -m studies.control_tasks.train_base pendulum --out /work/runs/control_tasks/pendulum``.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from pathlib import Path

import gymnasium as gym
import stable_baselines3
import torch
from stable_baselines3.common.callbacks import CheckpointCallback
from stable_baselines3.common.logger import configure

import torchrl_multicalf.envs  # noqa: F401  (registers the cart-pole swing-up)
from studies.control_tasks.tasks import TASKS, make_base_ppo
from torchrl_multicalf.agents.checkpoint import library_versions
from torchrl_multicalf.atomic_write import atomic_write

SNAPSHOT_EVERY = 3_000


def _cpu_name() -> str:
    """The CPU's model name (Linux), else ``platform.processor()``."""
    cpuinfo = Path("/proc/cpuinfo")
    if cpuinfo.exists():
        for line in cpuinfo.read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("task", choices=sorted(TASKS), help="which control task's base to train")
    parser.add_argument(
        "--out", type=Path, required=True, help="run directory (snapshots, logs); keep it outside the repo"
    )
    parser.add_argument("--num-threads", type=int, default=1, help="torch threads")
    parser.add_argument("--total-timesteps", type=int, default=None, help="override the published run length")
    parser.add_argument("--snapshot-every", type=int, default=SNAPSHOT_EVERY, help="steps between snapshots")
    args = parser.parse_args()

    torch.set_num_threads(args.num_threads)
    task = TASKS[args.task]
    total = task.total_timesteps if args.total_timesteps is None else args.total_timesteps
    args.out.mkdir(parents=True, exist_ok=True)
    model = make_base_ppo(task, gym.make(task.env_id), device="cpu", verbose=0)
    model.set_logger(configure(str(args.out), ["csv"]))
    snapshots = CheckpointCallback(
        save_freq=args.snapshot_every, save_path=str(args.out / "snapshots"), name_prefix="ppo"
    )
    start = time.perf_counter()
    model.learn(total_timesteps=total, callback=snapshots)
    wall = time.perf_counter() - start
    model.save(args.out / "snapshots" / f"ppo_final_{model.num_timesteps}_steps.zip")
    run = {
        "task": task.name,
        "env_id": task.env_id,
        "seed": task.train_seed,
        "total_timesteps": total,
        "num_timesteps": model.num_timesteps,
        "final_learning_rate": task.final_learning_rate,
        "ppo_kwargs": task.ppo_kwargs,
        "snapshot_every": args.snapshot_every,
        "wall_s": round(wall, 1),
        "num_threads": args.num_threads,
        "versions": {**library_versions(), "stable_baselines3": stable_baselines3.__version__},
        "machine": platform.machine(),
        "cpu": _cpu_name(),
        "cpu_count": os.cpu_count(),
    }
    atomic_write((args.out / "run.json"), json.dumps(run, indent=2) + "\n")


if __name__ == "__main__":
    main()
