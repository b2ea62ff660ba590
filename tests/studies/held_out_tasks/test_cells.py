"""The held-out cells: the registered options, the goal lock's flag, and the runner's accounting with early ends."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from studies.control_tasks.cells import RULES
from studies.held_out_tasks.cells import (
    HELD_OUT_RULES,
    goal_lock_flag,
    make_cell_policy,
    relax_for,
    rule_options,
    run_cell,
)
from studies.held_out_tasks.run_cell import cell_is_complete, cell_name
from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.controllers import TreasureCollectingRobotController
from torchrl_multicalf.testing import ConstantActor, LinearValue

SEEDS = [20260801, 20260802]


def test_the_rules_are_the_control_tasks():
    assert list(HELD_OUT_RULES) == ["calf_and", "calf", "multicalf_relative_lock", "multicalf_relative"]
    assert all(HELD_OUT_RULES[name] is RULES[name] for name in HELD_OUT_RULES)


def test_options_take_the_tasks_settings():
    auv, robot = rule_options("calf", "auv", "moderate"), rule_options("calf_and", "robot", "high")
    assert (auv.nu, auv.value_clip, auv.acceptance) == (0.04, 0.0, "or")
    assert (robot.nu, robot.value_clip, robot.acceptance) == (0.05, 50.0, "and")
    relaxed = relax_for("balanced", 1500)
    mean = sum(relaxed.p_relax * relaxed.decay**t for t in range(1500)) / 1500
    assert relaxed.p_relax == 1.0 and mean == pytest.approx(0.5, abs=1e-12)
    with pytest.raises(ValueError, match="rule must be one of"):
        rule_options("multicalf_paper", "auv", "high")


def test_the_goal_lock_flags():
    robot = goal_lock_flag("robot").in_goal
    obs = torch.zeros(3, 9)
    obs[:, 0:2] = torch.tensor([[0.0, 0.5], [0.04, 0.5], [0.0, 0.56]])
    assert robot(obs).flatten().tolist() == [True, True, False]
    auv = goal_lock_flag("auv").in_goal
    obs = torch.zeros(2, 7)
    obs[:, 0:2] = torch.tensor([[0.55, 4.0], [0.57, 4.0]])  # 0.15 and 0.17 beside the hole
    assert auv(obs).flatten().tolist() == [True, False]


def test_conservative_is_the_fallback_trial_for_trial():
    # p_relax = 0: the base never acts, whatever it is; the trials end at their own steps (103 and 90)
    fallback = TreasureCollectingRobotController()
    alone = run_cell("robot", fallback, acting="fallback", seeds=SEEDS)
    components = (ConstantActor([3.0]), LinearValue([0.0] * 9, bias=100.0), fallback, LinearValue([0.0] * 9))
    for rule in ("calf_and", "multicalf_relative"):
        policy = make_cell_policy(rule, "robot", "conservative", components)
        assert isinstance(policy, MultiCALFModule)
        out = run_cell("robot", policy, seeds=SEEDS)
        assert out["returns"] == alone["returns"] and out["lengths"] == [103, 90]
        assert out["fallback_steps"] == [103, 90] and out["fallback_share"] == 1.0 and out["goal"] == [True, True]


def test_a_base_that_turns_in_place_never_reaches_the_goal():
    out = run_cell("robot", ConstantActor([3.0]), acting="base", seeds=SEEDS)
    assert out["lengths"] == [1000, 1000] and out["goal"] == [False, False] and out["fallback_steps"] == [0, 0]
    assert out["mean_return"] == float(np.mean(np.asarray(out["returns"], dtype=np.float32), dtype=np.float64))


def test_acting_is_required_for_a_single_policy():
    with pytest.raises(ValueError, match="acting names the component"):
        run_cell("robot", ConstantActor([0.0]), seeds=SEEDS)


def test_cell_files(tmp_path):
    assert cell_name("robot", "Mid", "calf", "guarded") == "robot-Mid-calf-guarded"
    path = tmp_path / "c.json"
    path.write_text('{"seeds": [1], "returns": [1.0]}')
    assert not cell_is_complete(path) and not cell_is_complete(tmp_path / "missing.json")
