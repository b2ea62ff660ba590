"""The Lagrangian study's stages, comparisons and page, as registered (``studies/lagrangian/registration.py``).

``python -m studies.lagrangian.compare`` reads each task's snapshot table (``evaluate_snapshots``), fixes the stages by
the registered rule (``stages.json``: the snapshot nearest each published Lagrangian return on the published seeds,
ties to the earlier), runs each stage on the combination's trials, pairs it trial by trial with the control tasks'
``calf_and`` 'balanced' cell of the same stage and with that stage's better component, and writes
``docs/results/lagrangian/comparison.json``, ``multiplier.png`` and the tables of ``docs/results/lagrangian.md``.
"""

from __future__ import annotations

import csv
import json
from pathlib import Path
from typing import Any

import numpy as np

from studies.control_tasks.tasks import TASKS as CONTROL_TASKS
from studies.control_tasks.tasks import run_task_trials
from studies.lagrangian.evaluate_snapshots import TimedPolicy
from studies.lagrangian.registration import COMPARED_MODE, COMPARED_RULE, MARGIN_FRACTION, TASKS, TRIAL_SEEDS
from torchrl_multicalf.agents import load_ppo
from torchrl_multicalf.agents.checkpoint import read_checkpoint, sha256_of
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.evaluation.pair_map import meaningful_margin, verdict
from torchrl_multicalf.evaluation.paired_comparison import paired_difference
from torchrl_multicalf.evaluation.stats import clopper_pearson

ROOT = Path(__file__).resolve().parents[2]
RESULTS = ROOT / "docs" / "results" / "lagrangian"
CELLS = ROOT / "docs" / "results" / "control_tasks" / "rerun" / "cells"
TRAINING = ROOT / "studies" / "lagrangian" / "training"
STAGES = ("Low", "Mid", "High")
PAGE = ROOT / "docs" / "results" / "lagrangian.md"
TABLE_BEGIN = "<!-- lagrangian tables: begin (written by studies/lagrangian/compare.py) -->"
TABLE_END = "<!-- lagrangian tables: end -->"


def nearest_stage(rows: list[dict[str, str]], target: float) -> dict[str, str]:
    """The row whose ``published_mean_return`` is nearest ``target`` (ties: the fewer frames).

    Examples:
        >>> rows = [{"frames": "2", "published_mean_return": "-10"}, {"frames": "1", "published_mean_return": "-30"}]
        >>> nearest_stage(rows, -20.0)["frames"], nearest_stage(rows, -12.0)["frames"]
        ('1', '2')
    """
    ordered = sorted(rows, key=lambda r: int(r["frames"]))
    return min(ordered, key=lambda r: abs(float(r["published_mean_return"]) - target))


def select_stages(task: str) -> dict[str, Any]:
    """The registered stages of ``task`` from its snapshot table."""
    with open(RESULTS / f"{task}_snapshots.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    stages = {}
    for stage, (ret, goal) in TASKS[task].published.items():
        row = nearest_stage(rows, ret)
        stages[stage] = {
            "published_return": ret,
            "published_goal_rate": goal,
            "file": row["file"],
            "frames": int(row["frames"]),
            "sha256": row["sha256"],
            "return_on_published_seeds": float(row["published_mean_return"]),
            "goal_rate_on_published_seeds": float(row["published_goal_rate"]),
            "multiplier": float(row["multiplier"]),
        }
    return stages


def _cell(task: str, stage: str, name: str) -> dict[str, Any]:
    file = f"{task}-fallback.json" if name == "fallback" else f"{task}-{stage}-{name}.json"
    cell = json.loads((CELLS / file).read_text())
    if list(cell["seeds"]) != list(TRIAL_SEEDS):
        raise ValueError(f"{file} was not run on the registered trials.")
    return cell


def _goal(goal: np.ndarray) -> dict[str, Any]:
    k = int(goal.sum())
    return {"rate": k / goal.size, "ci95": list(clopper_pearson(k, goal.size))}


def compare_stage(task: str, stage: str, entry: dict[str, Any]) -> dict[str, Any]:
    """One registered stage on the combination's trials, paired with ``calf_and`` and with the better component."""
    path = TRAINING / task / "snapshots" / entry["file"]
    if sha256_of(path) != entry["sha256"]:
        raise ValueError(f"{path} does not match the stage's registered SHA-256.")
    actor, _ = load_ppo(path)
    horizon = int(read_checkpoint(path)["weights"]["constraint"]["time_horizon"])
    out = run_task_trials(CONTROL_TASKS[task], TimedPolicy(actor, horizon), seeds=TRIAL_SEEDS)
    lag = out.returns.astype(np.float64)
    base, fallback = _cell(task, stage, "base"), _cell(task, stage, "fallback")
    better = base if base["mean_return"] >= fallback["mean_return"] else fallback
    margin = meaningful_margin(better["returns"], MARGIN_FRACTION)
    result = {
        "stage": entry,
        "lagrangian": {"mean_return": out.mean_return, "ci95": out.ci95, "goal": _goal(out.goal)},
        "returns": lag.tolist(),
        "goal_per_trial": out.goal.tolist(),
        "better_component": "base" if better is base else "fallback",
        "margin": margin,
    }
    combined = _cell(task, stage, f"{COMPARED_RULE}-{COMPARED_MODE}")
    for name, cell in ((f"{COMPARED_RULE} {COMPARED_MODE}", combined), ("better component", better)):
        d = paired_difference(lag, np.asarray(cell["returns"], dtype=np.float64), meaningful=0.0)
        lo, hi = d["ci95"]
        other_goal = np.asarray(cell["goal"], dtype=bool)
        result[name] = {
            "mean_return": cell["mean_return"],
            "goal": _goal(other_goal),
            "difference": d["mean"],
            "ci95": [lo, hi],
            "p": d["p"],
            "verdict": verdict(lo, hi, d["p"], lag.size, margin=margin),
            "goal_only_lagrangian": int((out.goal & ~other_goal).sum()),
            "goal_only_other": int((~out.goal & other_goal).sum()),
        }
    return result


def multiplier_figure(path: Path) -> None:
    """Each task's multiplier and the constraint's estimate per batch (the run's scalars)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(TASKS), figsize=(5.5 * len(TASKS), 3.4), squeeze=False)
    for ax, task in zip(axes[0], TASKS, strict=True):
        scalars = next((TRAINING / task).glob("*/scalars/train"), None)
        if scalars is None:
            ax.set_title(f"{task}: not trained")
            continue
        lam = np.loadtxt(scalars / "lagrange_multiplier.csv", delimiter=",", ndmin=2)
        cost = np.loadtxt(scalars / "episode_cost.csv", delimiter=",", ndmin=2)
        ax.plot(lam[:, 0], lam[:, 1], "-", color="C0")
        ax.set_ylabel("lambda", color="C0")
        twin = ax.twinx()
        twin.plot(cost[:, 0], cost[:, 1], ".", color="C3")
        twin.axhline(0.05, color="grey", lw=0.8, ls="--")
        twin.set_ylim(-0.05, 1.05)
        twin.set_ylabel("episodes ending outside the goal", color="C3")
        ax.set_xlabel("frames")
        ax.set_title(f"{task}: PPO-Lagrangian")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _pct(goal: dict[str, Any]) -> str:
    lo, hi = goal["ci95"]
    return f"{100 * goal['rate']:.0f}% [{100 * lo:.0f}, {100 * hi:.0f}]"


def tables(report: dict[str, Any]) -> str:
    """The page's tables: the stages beside the published rows, then the registered comparisons."""
    lines = [
        "| task | stage | snapshot (frames) | lambda | published seeds: return, goal | published row | "
        "our trials: return +/- half-width, goal (95% CI) |",
        "|---|---|---|---|---|---|---|",
    ]
    for task, stages in report.items():
        for stage, r in stages.items():
            e, lag = r["stage"], r["lagrangian"]
            lines.append(
                f"| {task} | {stage} | {e['frames']:,} | {e['multiplier']:.3f} | {e['return_on_published_seeds']:.1f}, "
                f"{100 * e['goal_rate_on_published_seeds']:.0f}% | {e['published_return']:.1f}, "
                f"{100 * e['published_goal_rate']:.0f}% | {lag['mean_return']:.1f} +/- {lag['ci95']:.1f}, "
                f"{_pct(lag['goal'])} |"
            )
    lines += [
        "",
        "| task | stage | against | its return | its goal | Lagrangian - it, per trial [95% CI] | p | margin | "
        "verdict | goal only Lagrangian / only it |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for task, stages in report.items():
        for stage, r in stages.items():
            for name in (f"{COMPARED_RULE} {COMPARED_MODE}", "better component"):
                c = r[name]
                label = name if name != "better component" else f"better component ({r['better_component']})"
                lo, hi = c["ci95"]
                lines.append(
                    f"| {task} | {stage} | {label} | {c['mean_return']:.1f} | {_pct(c['goal'])} | "
                    f"{c['difference']:+.1f} [{lo:+.1f}, {hi:+.1f}] | {c['p']:.4f} | {r['margin']:.1f} | "
                    f"{c['verdict']} | {c['goal_only_lagrangian']} / {c['goal_only_other']} |"
                )
    return "\n".join(lines) + "\n"


def write_page(report: dict[str, Any]) -> None:
    """Replaces the page's tables (between its markers) with :func:`tables`."""
    text = PAGE.read_text()
    head, rest = text.split(TABLE_BEGIN, 1)
    _, tail = rest.split(TABLE_END, 1)
    atomic_write(PAGE, head + TABLE_BEGIN + "\n" + tables(report) + TABLE_END + tail)


def main() -> None:
    report: dict[str, Any] = {}
    for task in TASKS:
        if not (RESULTS / f"{task}_snapshots.csv").is_file():
            print(f"{task}: no snapshot table yet (python -m studies.lagrangian.evaluate_snapshots {task} ...)")
            continue
        stages = select_stages(task)
        atomic_write(RESULTS / f"{task}_stages.json", json.dumps(stages, indent=2) + "\n")
        report[task] = {stage: compare_stage(task, stage, stages[stage]) for stage in STAGES}
        for stage, r in report[task].items():
            c = r[f"{COMPARED_RULE} {COMPARED_MODE}"]
            print(
                f"{task} {stage}: lagrangian {r['lagrangian']['mean_return']:.1f} "
                f"(goal {100 * r['lagrangian']['goal']['rate']:.0f}%) vs calf_and {c['mean_return']:.1f} "
                f"(goal {100 * c['goal']['rate']:.0f}%): {c['difference']:+.1f} {c['verdict']}",
                flush=True,
            )
    atomic_write(RESULTS / "comparison.json", json.dumps(report, indent=1) + "\n")
    multiplier_figure(RESULTS / "multiplier.png")
    if PAGE.is_file():
        write_page(report)


if __name__ == "__main__":
    main()
