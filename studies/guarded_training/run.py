"""Guarded against plain TD3 training (pre-registered in docs/results/guarded_training.md).

Trains TD3 seeds 0, 1, 2 with three arms each, one run at a time: plain (``multicalf.enabled=false``), guarded by
``MultiCALFModule`` as the collector's policy (``module``) and guarded by ``MultiCALFTransform`` on the env
(``transform``), on one task: ``pendulum`` (Pendulum-v1 and the energy swing-up controller, ``conf/td3_guarded.yaml``)
or ``linear`` (the double integrator and the LQR controller, ``conf/td3_guarded_linear.yaml``). Then it summarises
every run's logs: the TD3 actor's evaluation return over frames, the fraction of training episodes that ended in the
goal set, their worst distance from it, and the base actions per episode against the budget; the alternative alone is
evaluated with the same protocol. Runs whose folder already holds a finished run are not trained again.

    python -m studies.guarded_training.run --task linear --runs outputs/guarded --out docs/results/guarded_training
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import DictConfig

from studies.guarded_training.arms import ARMS, SEEDS, run_scalars, summarize

REPO_ROOT = Path(__file__).resolve().parents[2]
#: per task, its config (``conf/``): env, frame budget, horizon, goal set and guard settings are read from it
TASKS = {"pendulum": "td3_guarded", "linear": "td3_guarded_linear"}
# the order the runs were registered in: per task, arms in this order, seeds inside
RUN_ORDER = {"linear": ("plain", "guarded", "transform"), "pendulum": ("transform", "plain", "guarded")}


def task_config(task: str) -> DictConfig:
    """The task's composed training config."""
    with initialize_config_dir(config_dir=str(REPO_ROOT / "conf"), version_base="1.3"):
        return compose(config_name=TASKS[task])


def train(run: Path, task: str, seed: int, arm: str) -> None:
    cfg = task_config(task)
    ev = run_scalars(run, cfg.env.name, "eval/reward.csv")
    if (run / "td3.pt").is_file() and ev and ev[-1][0] >= cfg.collector.total_frames:
        return
    cmd = [
        sys.executable,
        str(REPO_ROOT / "scripts" / "train_td3.py"),
        "--config-name",
        TASKS[task],
        *ARMS[arm],
        f"env.seed={seed}",
        f"hydra.run.dir={run}",
    ]
    print(f"[guarded_training] {task} {arm} seed {seed}", flush=True)
    subprocess.run(cmd, check=True, cwd=REPO_ROOT, env={**os.environ, "RL_WARNINGS": "0"})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--task", choices=sorted(TASKS), default="pendulum")
    parser.add_argument("--runs", type=Path, default=REPO_ROOT / "outputs" / "guarded")
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "outputs" / "guarded" / "summary")
    parser.add_argument("--summary-only", action="store_true", help="only summarise the runs already there")
    parser.add_argument("--train-only", action="store_true", help="only train")
    args = parser.parse_args(argv)
    runs = args.runs / args.task
    if not args.summary_only:
        for arm in RUN_ORDER[args.task]:
            for seed in SEEDS:
                train(runs / f"{arm}_s{seed}", args.task, seed, arm)
    if not args.train_only:
        out = args.out / args.task
        out.mkdir(parents=True, exist_ok=True)
        print(summarize(task_config(args.task), args.task, runs, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
