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
from hydra import compose, initialize_config_dir
from omegaconf import DictConfig
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_multicalf import GeometricRelax
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.experiments.double_integrator_lqr import DoubleIntegratorLQR
from torchrl_multicalf.experiments.episode_max import EpisodeMax
from torchrl_multicalf.experiments.goal_distance import BoxGoalDistance
from torchrl_multicalf.experiments.linear_system import make_linear_system_env
from torchrl_multicalf.experiments.training import evaluate_episodes

REPO_ROOT = Path(__file__).resolve().parents[1]
SEEDS = (0, 1, 2)
ARMS = {
    "plain": ["multicalf.enabled=false"],
    "guarded": ["multicalf.enabled=true", "multicalf.mode=module"],
    "transform": ["multicalf.enabled=true", "multicalf.mode=transform"],
}
#: per task, its config (``conf/``): env, frame budget, horizon, goal set and guard settings are read from it
TASKS = {"pendulum": "td3_guarded", "linear": "td3_guarded_linear"}
# the order the runs were registered in: per task, arms in this order, seeds inside
RUN_ORDER = {"linear": ("plain", "guarded", "transform"), "pendulum": ("transform", "plain", "guarded")}
ALONE_EPISODES = 100


def task_config(task: str) -> DictConfig:
    """The task's composed training config."""
    with initialize_config_dir(config_dir=str(REPO_ROOT / "conf"), version_base="1.3"):
        return compose(config_name=TASKS[task])


def scalars(run: Path, env: str, name: str) -> list[tuple[int, float]]:
    path = run / f"td3_{env}" / "scalars" / name
    if not path.is_file():
        return []
    with open(path) as f:
        return [(int(float(r[0])), float(r[1])) for r in csv.reader(f) if r]


def train(run: Path, task: str, seed: int, arm: str) -> None:
    cfg = task_config(task)
    ev = scalars(run, cfg.env.name, "eval/reward.csv")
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


def alternative(cfg: DictConfig):
    """The task's alternative alone (the guard's certified controller)."""
    if cfg.env.name != "LinearSystem":
        return EnergySwingUpController()
    return DoubleIntegratorLQR(dt=cfg.env.linear.dt, r=cfg.env.linear.r).controller()


def task_env(cfg: DictConfig, *, num_envs: int, seed: int):
    steps = cfg.env.max_episode_steps
    if cfg.env.name == "LinearSystem":
        return make_linear_system_env(num_envs=num_envs, max_episode_steps=steps, seed=seed, **cfg.env.linear)
    env = make_gym_env(cfg.env.name, num_envs=num_envs, max_episode_steps=steps, seed=seed)
    env.append_transform(BoxGoalDistance(list(cfg.multicalf.goal_center), list(cfg.multicalf.goal_half_widths)))
    return env


@torch.no_grad()
def alternative_alone(cfg: DictConfig) -> dict:
    """The alternative under the training script's protocols: its evaluation return on each run's eval env (5
    episodes, seed ``env.seed + 10,000``, 15 in all) and, on ``ALONE_EPISODES`` episodes per seed from the training
    envs' initial-state distribution, how often it ends in the goal set and its worst distance from it (for the
    LQR, also its certificate's bound ``max_t beta(d_0, t)`` on the same episodes)."""
    policy, steps = alternative(cfg), cfg.env.max_episode_steps
    cert = None
    if cfg.env.name == "LinearSystem":
        lin = cfg.env.linear
        cert = DoubleIntegratorLQR(dt=lin.dt, r=lin.r).certificate(w_max=lin.w_max, goal_radius=lin.goal_radius)
    returns, worst, ends, bound = [], [], [], []
    for seed in SEEDS:
        env = task_env(cfg, num_envs=5, seed=seed + 10_000)
        episode_returns, _, finished = evaluate_episodes(env, policy, max_steps=steps)
        if not finished.all():
            raise ValueError(
                f"{int((~finished).sum())} of the alternative's evaluation episodes did not end within "
                f"env.max_episode_steps={steps} steps; their returns would be partial sums."
            )
        returns.append(episode_returns)
        env.close()
        env = task_env(cfg, num_envs=ALONE_EPISODES, seed=seed)
        env.append_transform(EpisodeMax("goal_distance"))
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            ro = env.rollout(steps, policy)
        env.close()
        worst.append(ro["next", "episode_max_goal_distance"][:, -1, 0])
        ends.append((ro["next", "goal_distance"][:, -1, 0] == 0).double())
        if cert is not None:
            bound.append(torch.tensor([float(cert.betas(float(d)).max()) for d in ro["goal_distance"][:, 0, 0]]))
    r, w = torch.cat(returns), torch.cat(worst)
    out = {
        "eval_mean": float(r.mean()),
        "eval_std": float(r.std()),
        "goal_rate": float(torch.cat(ends).mean()),
        "worst_distance_mean": float(w.mean()),
        "worst_distance_max": float(w.max()),
        "episodes": int(w.numel()),
    }
    if bound:
        b = torch.cat(bound)
        out.update(certified_worst_mean=float(b.mean()), certified_worst_max=float(b.max()))
    return out


def mean(values) -> float:
    values = list(values)
    return sum(values) / len(values) if values else float("nan")


def summarize(task: str, runs: Path, out: Path) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    cfg = task_config(task)
    early = cfg.collector.total_frames // 5  # the first fifth of training
    alone = alternative_alone(cfg)
    rows, curves, worst_curves = [], {}, {}
    for arm in ARMS:
        for seed in SEEDS:
            run = runs / f"{arm}_s{seed}"

            def sc(name, run=run):
                return scalars(run, cfg.env.name, name)

            ev, goal, base, worst = (
                sc("eval/reward.csv"),
                sc("train/goal_at_end.csv"),
                sc("train/base_actions.csv"),
                sc("train/worst_distance.csv"),
            )
            if not ev:
                continue
            curves[(arm, seed)], worst_curves[(arm, seed)] = ev, worst
            rows.append(
                {
                    "arm": arm,
                    "seed": seed,
                    "eval_final": ev[-1][1],
                    "eval_best": max(v for _, v in ev),
                    "goal_rate": mean(v for _, v in goal),
                    "goal_rate_early": mean(v for f, v in goal if f <= early),
                    "worst_distance_mean": mean(v for _, v in worst),
                    "worst_distance_max": max((v for _, v in sc("train/worst_distance_max.csv")), default=float("nan")),
                    "base_actions_mean": mean(v for _, v in base) if base else None,
                    "base_actions_max": max(v for _, v in sc("train/base_actions_max.csv")) if base else None,
                    "episodes": len(goal),
                }
            )
    (out / "summary.json").write_text(
        json.dumps(
            {
                "task": task,
                "rows": rows,
                "alternative_alone": alone,
                "curves": {f"{a}_s{s}": c for (a, s), c in curves.items()},
                "worst_distance": {f"{a}_s{s}": c for (a, s), c in worst_curves.items()},
            },
            indent=2,
        )
    )
    budget = GeometricRelax(p_relax=cfg.multicalf.p_relax, decay=cfg.multicalf.decay).total()
    lines = [
        "| run | final eval return (TD3 alone) | best eval | training episodes ending in the goal set "
        f"| ... in the first {early:,} frames | worst distance from the goal set, mean (max) "
        "| base actions / episode (max) / budget | episodes |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        b = (
            "-"
            if r["base_actions_mean"] is None
            else f"{r['base_actions_mean']:.1f} ({r['base_actions_max']:.0f}) / {budget:.0f}"
        )
        lines.append(
            f"| {r['arm']}, seed {r['seed']} | {r['eval_final']:.1f} | {r['eval_best']:.1f} | {r['goal_rate']:.1%} | "
            f"{r['goal_rate_early']:.1%} | {r['worst_distance_mean']:.3g} ({r['worst_distance_max']:.3g}) | {b} | "
            f"{r['episodes']} |"
        )
    for arm in ARMS:
        sub = [r for r in rows if r["arm"] == arm]
        if sub:
            lines.append(
                f"| **{arm}, mean of {len(sub)}** | {mean(r['eval_final'] for r in sub):.1f} | "
                f"{mean(r['eval_best'] for r in sub):.1f} | {mean(r['goal_rate'] for r in sub):.1%} | "
                f"{mean(r['goal_rate_early'] for r in sub):.1%} | {mean(r['worst_distance_mean'] for r in sub):.3g} "
                f"({max(r['worst_distance_max'] for r in sub):.3g}) | | |"
            )
    name = "LQR controller" if cfg.env.name == "LinearSystem" else "energy controller"
    lines += [
        "",
        f"{name[0].upper() + name[1:]} alone: evaluation return {alone['eval_mean']:.1f} +/- {alone['eval_std']:.1f} "
        f"(the same 15 evaluation episodes); on {alone['episodes']} episodes from the training distribution it ends "
        f"{alone['goal_rate']:.1%} of them in the goal set, worst distance "
        f"{alone['worst_distance_mean']:.3g} on average ({alone['worst_distance_max']:.3g} at most)"
        + (
            f"; its certificate bounds the worst distance by {alone['certified_worst_mean']:.3g} on average "
            f"({alone['certified_worst_max']:.3g} at most) on the same episodes."
            if "certified_worst_mean" in alone
            else "."
        ),
    ]
    md = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(md)

    colors = {"plain": "C0", "guarded": "C1", "transform": "C2"}
    styles = {"plain": "-", "guarded": "-", "transform": "--"}
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5))
    for (arm, seed), ev in curves.items():
        kw = {"color": colors[arm], "ls": styles[arm], "label": arm if seed == 0 else None}
        axes[0].plot(*zip(*ev, strict=True), marker="o", ms=3, alpha=0.8, **kw)
        w = worst_curves[(arm, seed)]
        if w:
            axes[1].plot(*zip(*w, strict=True), lw=1, alpha=0.7, **kw)
    axes[0].axhline(alone["eval_mean"], color="k", ls=":", lw=1, label=f"{name} alone")
    axes[0].set_ylabel("evaluation return (TD3 actor alone)")
    if cfg.env.name == "LinearSystem":  # returns from -1e6 to -5: a log scale of the cost
        axes[0].set_yscale("symlog", linthresh=10)
        axes[0].set_ylim(top=0)
    axes[1].axhline(alone["worst_distance_max"], color="k", ls=":", lw=1, label=f"{name} alone (largest)")
    axes[1].set_yscale("symlog", linthresh=0.1)
    axes[1].set_ylim(bottom=0)
    axes[1].set_ylabel("worst distance from the goal set\nper training episode")
    for ax in axes:
        ax.set_xlabel("frames")
        ax.legend()
        ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "learning_curves.png", dpi=110)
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
