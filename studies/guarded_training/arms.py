"""The guarded-training study's summary (docs/results/guarded_training.md): runs' logs, the alternative alone, tables.

``studies/guarded_training/run.py`` trains the runs (plain TD3 and TD3 guarded by Multi-CALF, in module and transform
mode, three seeds each) and calls :func:`summarize`, which reads each run's CSV logs (:func:`run_scalars`), evaluates
the task's alternative alone under the same protocols (:func:`alternative_alone`) and writes ``summary.json``,
``summary.md`` (:func:`summary_markdown`) and ``learning_curves.png``.
"""

from __future__ import annotations

import csv
import json
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.controllers.double_integrator_lqr import DoubleIntegratorLQR
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.episode_max import EpisodeMax
from torchrl_multicalf.envs.goal_distance import BoxGoalDistance
from torchrl_multicalf.envs.linear_system import make_linear_system_env
from torchrl_multicalf.schedules import GeometricRelax
from torchrl_multicalf.training.helpers import evaluate_episodes

__all__ = ["ARMS", "SEEDS", "alternative_alone", "run_rows", "run_scalars", "summarize", "summary_markdown"]

SEEDS = (0, 1, 2)
#: the arms of the study and their overrides of the task's training config
ARMS = {
    "plain": ["multicalf.enabled=false"],
    "guarded": ["multicalf.enabled=true", "multicalf.mode=module"],
    "transform": ["multicalf.enabled=true", "multicalf.mode=transform"],
}
ALONE_EPISODES = 100


def run_scalars(run: Path, env: str, name: str) -> list[tuple[int, float]]:
    """``(frames, value)`` rows of a training run's CSV log ``name`` (e.g. ``"eval/reward.csv"``); none if absent.

    Examples:
        >>> import tempfile
        >>> run = Path(tempfile.mkdtemp())
        >>> (run / "td3_Pendulum-v1" / "scalars" / "eval").mkdir(parents=True)
        >>> _ = (run / "td3_Pendulum-v1" / "scalars" / "eval" / "reward.csv").write_text("2000,-1200.5\\n4000,-800\\n")
        >>> run_scalars(run, "Pendulum-v1", "eval/reward.csv"), run_scalars(run, "Pendulum-v1", "x.csv")
        ([(2000, -1200.5), (4000, -800.0)], [])
    """
    path = run / f"td3_{env}" / "scalars" / name
    if not path.is_file():
        return []
    with open(path) as f:
        return [(int(float(r[0])), float(r[1])) for r in csv.reader(f) if r]


def _mean(values: Iterable[float]) -> float:
    values = list(values)
    return sum(values) / len(values) if values else float("nan")


def _alternative(cfg: DictConfig):
    """The task's alternative alone (the guard's certified controller)."""
    if cfg.env.name != "LinearSystem":
        return EnergySwingUpController()
    return DoubleIntegratorLQR(dt=cfg.env.linear.dt, r=cfg.env.linear.r).controller()


def _task_env(cfg: DictConfig, *, num_envs: int, seed: int):
    steps = cfg.env.max_episode_steps
    if cfg.env.name == "LinearSystem":
        return make_linear_system_env(num_envs=num_envs, max_episode_steps=steps, seed=seed, **cfg.env.linear)
    env = make_gym_env(cfg.env.name, num_envs=num_envs, batch_mode="vector", max_episode_steps=steps, seed=seed)
    env.append_transform(BoxGoalDistance(list(cfg.multicalf.goal_center), list(cfg.multicalf.goal_half_widths)))
    return env


@torch.no_grad()
def alternative_alone(cfg: DictConfig) -> dict:
    """The alternative under the training script's protocols: its evaluation return on each run's eval env (5
    episodes, seed ``env.seed + 10,000``, 15 in all) and, on ``ALONE_EPISODES`` episodes per seed from the training
    envs' initial-state distribution, how often it ends in the goal set and its worst distance from it (for the
    LQR, also its certificate's bound ``max_t beta(d_0, t)`` on the same episodes)."""
    policy, steps = _alternative(cfg), cfg.env.max_episode_steps
    cert = None
    if cfg.env.name == "LinearSystem":
        lin = cfg.env.linear
        cert = DoubleIntegratorLQR(dt=lin.dt, r=lin.r).certificate(w_max=lin.w_max, goal_radius=lin.goal_radius)
    returns, worst, ends, bound = [], [], [], []
    for seed in SEEDS:
        env = _task_env(cfg, num_envs=5, seed=seed + 10_000)
        episode_returns, _, finished = evaluate_episodes(env, policy, max_steps=steps)
        if not finished.all():
            raise ValueError(
                f"{int((~finished).sum())} of the alternative's evaluation episodes did not end within "
                f"env.max_episode_steps={steps} steps; their returns would be partial sums."
            )
        returns.append(episode_returns)
        env.close()
        env = _task_env(cfg, num_envs=ALONE_EPISODES, seed=seed)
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


def run_rows(cfg: DictConfig, runs: Path, *, early: int) -> tuple[list[dict[str, Any]], dict, dict]:
    """One row per finished run ``runs/<arm>_s<seed>`` (its final and best evaluation, goal rates overall and in the
    first ``early`` frames, worst distances, base actions), and its evaluation and worst-distance curves."""
    rows, curves, worst_curves = [], {}, {}
    for arm in ARMS:
        for seed in SEEDS:
            run = runs / f"{arm}_s{seed}"

            def sc(name: str, run: Path = run) -> list[tuple[int, float]]:
                return run_scalars(run, cfg.env.name, name)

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
                    "goal_rate": _mean(v for _, v in goal),
                    "goal_rate_early": _mean(v for f, v in goal if f <= early),
                    "worst_distance_mean": _mean(v for _, v in worst),
                    "worst_distance_max": max((v for _, v in sc("train/worst_distance_max.csv")), default=float("nan")),
                    "base_actions_mean": _mean(v for _, v in base) if base else None,
                    "base_actions_max": max(v for _, v in sc("train/base_actions_max.csv")) if base else None,
                    "episodes": len(goal),
                }
            )
    return rows, curves, worst_curves


def summary_markdown(
    rows: Sequence[Mapping[str, Any]], alone: Mapping[str, Any], *, early: int, budget: float, name: str
) -> str:
    """The page's table: a row per run and a mean per arm, then the alternative ``name`` alone.

    Examples:
        >>> row = {"arm": "guarded", "seed": 0, "eval_final": -150.0, "eval_best": -140.0, "goal_rate": 0.97,
        ...     "goal_rate_early": 0.9, "worst_distance_mean": 0.5, "worst_distance_max": 2.0,
        ...     "base_actions_mean": 30.0, "base_actions_max": 60.0, "episodes": 100}
        >>> alone = {"eval_mean": -350.0, "eval_std": 20.0, "goal_rate": 1.0, "worst_distance_mean": 0.4,
        ...     "worst_distance_max": 1.0, "episodes": 300}
        >>> print(summary_markdown([row], alone, early=4000, budget=80.0, name="energy controller"))
        | run | final eval return (TD3 alone) | best eval | ... in the first 4,000 frames | ...
        |---|---|---|---|---|---|---|---|
        | guarded, seed 0 | -150.0 | -140.0 | 97.0% | 90.0% | 0.5 (2) | 30.0 (60) / 80 | 100 |
        | **guarded, mean of 1** | -150.0 | -140.0 | 97.0% | 90.0% | 0.5 (2) | | |
        <BLANKLINE>
        Energy controller alone: evaluation return -350.0 +/- 20.0 (the same 15 evaluation episodes); ...
    """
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
                f"| **{arm}, mean of {len(sub)}** | {_mean(r['eval_final'] for r in sub):.1f} | "
                f"{_mean(r['eval_best'] for r in sub):.1f} | {_mean(r['goal_rate'] for r in sub):.1%} | "
                f"{_mean(r['goal_rate_early'] for r in sub):.1%} | {_mean(r['worst_distance_mean'] for r in sub):.3g} "
                f"({max(r['worst_distance_max'] for r in sub):.3g}) | | |"
            )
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
    return "\n".join(lines) + "\n"


def summarize(cfg: DictConfig, task: str, runs: Path, out: Path) -> str:
    """Writes ``summary.json``, ``summary.md`` and ``learning_curves.png`` of the runs under ``runs`` into ``out``;
    returns the markdown. ``cfg`` is the task's composed training config."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    early = cfg.collector.total_frames // 5  # the first fifth of training
    alone = alternative_alone(cfg)
    rows, curves, worst_curves = run_rows(cfg, runs, early=early)
    atomic_write(
        (out / "summary.json"),
        json.dumps(
            {
                "task": task,
                "rows": rows,
                "alternative_alone": alone,
                "curves": {f"{a}_s{s}": c for (a, s), c in curves.items()},
                "worst_distance": {f"{a}_s{s}": c for (a, s), c in worst_curves.items()},
            },
            indent=2,
        ),
    )
    budget = GeometricRelax(p_relax=cfg.multicalf.p_relax, decay=cfg.multicalf.decay).total()
    name = "LQR controller" if cfg.env.name == "LinearSystem" else "energy controller"
    md = summary_markdown(rows, alone, early=early, budget=budget, name=name)
    atomic_write((out / "summary.md"), md)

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
