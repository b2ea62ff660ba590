"""Guarded against plain TD3 training (pre-registered in docs/results/guarded_training.md).

Trains TD3 seeds 0, 1, 2 with three arms each, one run at a time: plain (``multicalf.enabled=false``), guarded by
``MultiCALFModule`` as the collector's policy (``module``) and guarded by ``MultiCALFTransform`` on the env
(``transform``), on one task: ``pendulum`` (Pendulum-v1 and the energy swing-up controller, ``conf/td3_guarded.yaml``)
or ``linear`` (the double integrator and the LQR controller, ``conf/td3_guarded_linear.yaml``). Then it summarises
every run's logs: the TD3 actor's evaluation return over frames, the fraction of training episodes that ended in the
goal set, their worst distance from it, and the base actions per episode against the budget; the alternative alone is
evaluated with the same protocol. Runs whose folder already holds a finished run are not trained again.

    python scripts/guarded_training.py --task linear --runs outputs/guarded --out docs/results/guarded_training
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import torch
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.controllers.lqr import LQRController, lqr_gain
from torchrl_multicalf.controllers.lqr_certificate import LQRCertificate
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.experiments.episode_max import EpisodeMax
from torchrl_multicalf.experiments.goal_distance import BoxGoalDistance
from torchrl_multicalf.experiments.linear_system import double_integrator, make_linear_system_env
from torchrl_multicalf.experiments.training import evaluate_episodes

REPO_ROOT = Path(__file__).resolve().parents[1]
SEEDS = (0, 1, 2)
ARMS = {
    "plain": ["multicalf.enabled=false"],
    "guarded": ["multicalf.enabled=true", "multicalf.mode=module"],
    "transform": ["multicalf.enabled=true", "multicalf.mode=transform"],
}
# per task: config, env folder name, frame budget, steps per episode, the budget relax.total() (0.8 / (1 - 0.99))
TASKS = {
    "pendulum": {"config": "td3_guarded", "env": "Pendulum-v1", "frames": 20_000, "steps": 200},
    "linear": {"config": "td3_guarded_linear", "env": "LinearSystem", "frames": 10_000, "steps": 100},
}
# the order the runs were registered in: per task, arms in this order, seeds inside
RUN_ORDER = {"linear": ("plain", "guarded", "transform"), "pendulum": ("transform", "plain", "guarded")}
LINEAR = {"dt": 0.1, "w_max": 0.002, "x0_max": 1.0, "goal_radius": 0.1, "u_max": 10.0, "r": 0.1}  # as the config
PENDULUM_GOAL = ([1.0, 0.0, 0.0], [0.05, 0.05, 0.3])
ALONE_EPISODES = 100


def scalars(run: Path, env: str, name: str) -> list[tuple[int, float]]:
    path = run / f"td3_{env}" / "scalars" / name
    if not path.is_file():
        return []
    with open(path) as f:
        return [(int(float(r[0])), float(r[1])) for r in csv.reader(f) if r]


def train(run: Path, task: str, seed: int, arm: str) -> None:
    t = TASKS[task]
    ev = scalars(run, t["env"], "eval/reward.csv")
    if (run / "td3.pt").is_file() and ev and ev[-1][0] >= t["frames"]:
        return
    cmd = [
        sys.executable,
        str(REPO_ROOT / "scripts" / "train_td3.py"),
        "--config-name",
        t["config"],
        *ARMS[arm],
        f"env.seed={seed}",
        f"hydra.run.dir={run}",
    ]
    print(f"[guarded_training] {task} {arm} seed {seed}", flush=True)
    subprocess.run(cmd, check=True, cwd=REPO_ROOT, env={**os.environ, "RL_WARNINGS": "0"})


def controller_alone() -> tuple[float, float]:
    """The energy controller under the training script's evaluation protocol: 5 episodes on each run's eval env
    (seed ``env.seed + 10,000`` for the three seeds), 15 in all."""
    returns = []
    for seed in SEEDS:
        env = make_gym_env("Pendulum-v1", num_envs=5, max_episode_steps=200, seed=seed + 10_000)
        returns.append(evaluate_episodes(env, EnergySwingUpController(), max_steps=200)[0])
        env.close()
    all_returns = torch.cat(returns)
    return float(all_returns.mean()), float(all_returns.std())


def summarize(runs: Path, out: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    ctrl_mean, ctrl_std = controller_alone()
    rows, curves = [], {}
    for arm in ARMS:
        for seed in SEEDS:
            run = runs / f"{arm}_s{seed}"
            ev = scalars(run, "eval/reward.csv")
            goal = scalars(run, "train/goal_at_end.csv")
            base = scalars(run, "train/base_actions.csv")
            curves[(arm, seed)] = ev
            rows.append(
                {
                    "arm": arm,
                    "seed": seed,
                    "eval_final": ev[-1][1] if ev else float("nan"),
                    "eval_best": max(v for _, v in ev) if ev else float("nan"),
                    "goal_rate": sum(v for _, v in goal) / len(goal) if goal else float("nan"),
                    "goal_rate_first_4k": (lambda g: sum(g) / len(g) if g else float("nan"))(
                        [v for f, v in goal if f <= 4_000]
                    ),
                    "base_actions_mean": sum(v for _, v in base) / len(base) if base else None,
                    "base_actions_max": max(v for _, v in scalars(run, "train/base_actions_max.csv")) if base else None,
                    "episodes": len(goal),
                }
            )
    (out / "summary.json").write_text(
        json.dumps(
            {
                "rows": rows,
                "controller": [ctrl_mean, ctrl_std],
                "curves": {f"{a}_s{s}": c for (a, s), c in curves.items()},
            },
            indent=2,
        )
    )
    lines = [
        "| run | final eval return (TD3 alone) | best eval | training episodes ending in the goal box "
        "| ... in the first 4k frames | base actions / episode (max) | episodes |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        base = (
            "-"
            if r["base_actions_mean"] is None
            else f"{r['base_actions_mean']:.1f} ({r['base_actions_max']:.0f}) / 80"
        )
        lines.append(
            f"| {r['arm']}, seed {r['seed']} | {r['eval_final']:.1f} | {r['eval_best']:.1f} | "
            f"{r['goal_rate']:.1%} | {r['goal_rate_first_4k']:.1%} | {base} | {r['episodes']} |"
        )
    for arm in ARMS:
        sub = [r for r in rows if r["arm"] == arm]
        lines.append(
            f"| **{arm}, mean of 3** | {sum(r['eval_final'] for r in sub) / 3:.1f} | "
            f"{sum(r['eval_best'] for r in sub) / 3:.1f} | {sum(r['goal_rate'] for r in sub) / 3:.1%} | "
            f"{sum(r['goal_rate_first_4k'] for r in sub) / 3:.1%} | | |"
        )
    lines += ["", f"Energy controller alone, same evaluation: {ctrl_mean:.1f} +/- {ctrl_std:.1f}."]
    md = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(md)

    fig, ax = plt.subplots(figsize=(6, 4))
    for (arm, seed), ev in curves.items():
        if ev:
            ax.plot(
                *zip(*ev, strict=True),
                color="C0" if arm == "plain" else "C1",
                marker="o",
                ms=3,
                label=arm if seed == 0 else None,
                alpha=0.8,
            )
    ax.axhline(ctrl_mean, color="k", ls="--", lw=1, label="energy controller alone")
    ax.set_xlabel("frames")
    ax.set_ylabel("evaluation return (TD3 actor alone)")
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=120)
    plt.close(fig)
    return md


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
        print(summarize(args.task, runs, out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
