"""The held-out study's registration, pinned: a change to any registered value fails here."""

from __future__ import annotations

import csv
from pathlib import Path

import gymnasium as gym

import torchrl_multicalf.envs  # noqa: F401  (registers the ids)
from studies.held_out_tasks.registration import (
    CONFIRMATION_SEEDS,
    MARGIN_FRACTION,
    MODES,
    PRIMARY,
    RULES,
    STAGE_GOAL_WINDOW,
    STOPPING,
    TASKS,
    TRIAL_SEEDS,
)
from torchrl_multicalf.schedules import GeometricRelax

PUBLISHED = Path(__file__).resolve().parents[3] / "docs" / "results" / "held_out_tasks" / "published_main_results.csv"


def published(env: str, stage: str, method: str) -> dict[str, str]:
    with open(PUBLISHED, newline="") as f:
        (row,) = [
            r for r in csv.DictReader(f) if (r["environment"], r["checkpoint"], r["method"]) == (env, stage, method)
        ]
    return row


def test_trials_and_confirmation():
    assert TRIAL_SEEDS == tuple(20260801 + i for i in range(100))
    assert CONFIRMATION_SEEDS == tuple(20270801 + i for i in range(100))


def test_tasks_match_the_published_facts():
    for name, task in TASKS.items():
        assert gym.spec(task.env_id).max_episode_steps == task.horizon
        for stage in ("Low", "Mid", "High"):
            row = published(name, stage, "base")
            assert float(row["mean_episode_return"]) == task.stage_returns[stage]
            assert float(row["goal_reaching_rate"]) / 100 == task.stage_goal_rates[stage]
        assert float(published(name, "Low", "fallback")["mean_episode_return"]) == task.fallback_return
    auv, robot = TASKS["auv"], TASKS["robot"]
    assert (auv.nu, auv.critic_bound, auv.goal_lock_distance, auv.train_seed, auv.max_frames) == (
        0.04,
        0.0,
        0.16,
        0,
        2_000_000,
    )
    assert (robot.nu, robot.critic_bound, robot.goal_lock_distance, robot.train_seed, robot.max_frames) == (
        0.05,
        50.0,
        0.0,
        2,
        1_000_000,
    )


def test_modes_give_the_published_lambdas():
    lambdas = {
        1500: [0.99333363, 0.99822853, 0.9989372, 0.99949212, 0.99993097],
        1000: [0.99000043, 0.9973425, 0.99840551, 0.99923798, 0.99989642],
    }
    for horizon, expected in lambdas.items():
        got = [GeometricRelax.for_horizon_mean(b, horizon).decay for b in list(MODES.values())[1:]]
        assert [round(g, len(str(e)) - 2) for g, e in zip(got, expected, strict=True)] == expected


def test_rules_cells_and_hypotheses():
    assert RULES == ("calf_and", "calf", "multicalf_relative_lock", "multicalf_relative")
    assert len(RULES) * len(MODES) * 3 + 3 + 1 == 76
    assert (STAGE_GOAL_WINDOW, MARGIN_FRACTION, STOPPING.window) == (0.20, 0.1, 10)
    families = {}
    for h in PRIMARY:
        families.setdefault(h.family, []).append(h)
    assert {f: len(hs) for f, hs in families.items()} == {"P1": 18, "P2": 2, "P3": 2}
    assert {h.mode for h in families["P1"]} == {"moderate", "balanced", "high"}
    assert all((h.stage, h.mode) == ("High", "balanced") for h in families["P2"] + families["P3"])
    assert {h.rule for h in families["P3"]} == {"multicalf_relative_lock"}
