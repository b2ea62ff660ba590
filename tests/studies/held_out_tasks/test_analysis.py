"""The registered tests on synthetic cells: the margin, the one-sided sign flips, the goal condition, Holm."""

from __future__ import annotations

import json

import numpy as np
import pytest

from studies.held_out_tasks.analysis import evaluate_hypothesis, holm
from studies.held_out_tasks.registration import Hypothesis


def cells(tmp_path, rule_returns, rule_goal, *, base_mean=-100.0, fallback_goal=100):
    rng = np.random.default_rng(0)
    base = base_mean + rng.normal(0.0, 10.0, 100)
    fallback = base - 50.0  # the base is the better component
    for name, returns, goal in (
        ("robot-High-base", base, [False] * 100),
        ("robot-fallback", fallback, [True] * fallback_goal + [False] * (100 - fallback_goal)),
        ("robot-High-calf_and-balanced", base + rule_returns, rule_goal),
    ):
        cell = {"returns": [float(x) for x in returns], "goal": list(goal), "mean_return": float(np.mean(returns))}
        (tmp_path / f"{name}.json").write_text(json.dumps(cell))
    return base


def test_non_inferior_within_the_margin(tmp_path):
    base = cells(tmp_path, np.full(100, -0.5), [True] * 100)  # 0.5 worse than the base, margin about 1
    r = evaluate_hypothesis(Hypothesis("P1", "non_inferior", "robot", "High", "calf_and", "balanced"), tmp_path)
    assert r["better_component"] == "base" and r["margin"] == pytest.approx(0.1 * np.std(base))
    assert r["difference"] == pytest.approx(-0.5) and r["p"] < 1e-4  # every d + margin > 0


def test_superiority_needs_the_goal(tmp_path):
    cells(tmp_path, np.full(100, 5.0), [True] * 99 + [False])
    r = evaluate_hypothesis(Hypothesis("P2", "superior", "robot", "High", "calf_and", "balanced"), tmp_path)
    assert r["p"] < 1e-4 and not r["goal_kept"] and (r["goal"], r["goal_fallback"]) == (99, 100)


def test_missing_cells_are_named(tmp_path):
    with pytest.raises(FileNotFoundError, match="robot-High-base.json is missing"):
        evaluate_hypothesis(Hypothesis("P2", "superior", "robot", "High", "calf_and", "balanced"), tmp_path)


def test_holm_is_step_down():
    assert holm([0.001, 0.02, 0.04, 0.5]) == pytest.approx([0.004, 0.06, 0.08, 0.5])
