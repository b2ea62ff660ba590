"""The held-out study's registered tests: P1 (non-inferiority), P2 and P3 (superiority with the goal kept), Holm.

``python -m studies.held_out_tasks.analysis`` reads the cells (``run_cell``) and writes
``docs/results/held_out_tasks/primary.json``: for every hypothesis of ``registration.PRIMARY`` the stage's better
component, the margin, the paired difference, the raw one-sided sign-flip p-value and the Holm-adjusted one within
its family, and whether it holds. Exactly the tests registered on ``docs/results/held_out_tasks.md``; nothing else
is tested here.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import torch

from studies.held_out_tasks.registration import MARGIN_FRACTION, PRIMARY, Hypothesis
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.evaluation.pair_map import meaningful_margin
from torchrl_multicalf.evaluation.stats import bootstrap_ci, paired_sign_flip_test

ROOT = Path(__file__).resolve().parents[2]
CELLS = ROOT / "docs" / "results" / "held_out_tasks" / "cells"
ALPHA = 0.05


def holm(p_values: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values, in the given order (each capped at 1, monotone in the sorted order).

    Examples:
        >>> holm([0.01, 0.04, 0.03])
        [0.03, 0.06, 0.06]
        >>> holm([0.5])
        [0.5]
    """
    m = len(p_values)
    order = sorted(range(m), key=lambda i: p_values[i])
    adjusted = [0.0] * m
    running = 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (m - rank) * p_values[i]))
        adjusted[i] = running
    return adjusted


def _cell(name: str, cells: Path) -> dict[str, Any]:
    path = cells / f"{name}.json"
    if not path.is_file():
        raise FileNotFoundError(
            f"{path} is missing: run the registered cells first (python -m studies.held_out_tasks.run_cell)."
        )
    return json.loads(path.read_text())


def evaluate_hypothesis(h: Hypothesis, cells: Path = CELLS) -> dict[str, Any]:
    """One registered test on the cells: the difference against the better component and the raw p-value."""
    base, fallback = _cell(f"{h.task}-{h.stage}-base", cells), _cell(f"{h.task}-fallback", cells)
    better = base if base["mean_return"] >= fallback["mean_return"] else fallback
    rule = _cell(f"{h.task}-{h.stage}-{h.rule}-{h.mode}", cells)
    a = np.asarray(rule["returns"], dtype=np.float64)
    b = np.asarray(better["returns"], dtype=np.float64)
    margin = meaningful_margin(b, MARGIN_FRACTION)
    d = a - b
    lo, hi = bootstrap_ci(torch.as_tensor(d), resamples=10_000, seed=0)
    goal_kept = int(np.sum(rule["goal"])) >= int(np.sum(fallback["goal"]))
    if h.kind == "non_inferior":  # H0: mean d <= -margin, one-sided on d + margin
        p = paired_sign_flip_test(torch.as_tensor(d + margin), torch.zeros(d.size), alternative="greater")
    elif h.kind == "superior":  # H0: mean d <= 0, and the goal kept
        p = paired_sign_flip_test(torch.as_tensor(a), torch.as_tensor(b), alternative="greater")
    else:
        raise ValueError(f"unknown hypothesis kind {h.kind!r}")
    return {
        "family": h.family,
        "kind": h.kind,
        "task": h.task,
        "stage": h.stage,
        "rule": h.rule,
        "mode": h.mode,
        "better_component": "base" if better is base else "fallback",
        "margin": margin,
        "difference": float(d.mean()),
        "ci95": [lo, hi],
        "p": p,
        "goal_kept": goal_kept,
        "goal": int(np.sum(rule["goal"])),
        "goal_fallback": int(np.sum(fallback["goal"])),
    }


def analyse(cells: Path = CELLS) -> list[dict[str, Any]]:
    """Every registered hypothesis, Holm-adjusted within its family; ``holds`` as registered (P2/P3 need the goal)."""
    rows = [evaluate_hypothesis(h, cells) for h in PRIMARY]
    for family in sorted({r["family"] for r in rows}):
        members = [r for r in rows if r["family"] == family]
        for r, adjusted in zip(members, holm([r["p"] for r in members]), strict=True):
            r["p_holm"] = adjusted
            r["holds"] = adjusted < ALPHA and (r["kind"] == "non_inferior" or r["goal_kept"])
    return rows


def main() -> None:
    rows = analyse()
    atomic_write(CELLS.parent / "primary.json", json.dumps(rows, indent=1) + "\n")
    for r in rows:
        print(
            f"{r['family']} {r['task']} {r['stage']} {r['rule']} {r['mode']}: d {r['difference']:+.2f} "
            f"[{r['ci95'][0]:+.2f}, {r['ci95'][1]:+.2f}], margin {r['margin']:.2f}, p {r['p']:.4f}, "
            f"Holm {r['p_holm']:.4f}: {'holds' if r['holds'] else 'does not hold'}"
        )


if __name__ == "__main__":
    main()
