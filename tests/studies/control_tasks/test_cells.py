"""The control tasks' cells: budgets, rules, the batched trials, the goal flag, the shipped fallback values."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from studies.control_tasks.cells import (
    FALLBACK_VALUES,
    MODES,
    NU,
    ROOT,
    RULES,
    CellOutcome,
    budget_decay,
    load_components,
    make_cell_policy,
    make_trials_env,
    relax_for,
    rule_options,
    run_cell,
)
from studies.control_tasks.page import Cell, cell_tables, registered_cells
from studies.control_tasks.tasks import TASKS, run_task_trials, task_goal_flag
from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.agents import load_value
from torchrl_multicalf.agents.checkpoint import read_checkpoint, verify_sha256
from torchrl_multicalf.controllers import CartPoleSwingUpController, EnergySwingUpController
from torchrl_multicalf.envs import in_goal_box as _in_box

#: Two chaotic cart-pole trials (docs/results/control_tasks.md) and three others.
CARTPOLE_SEEDS = [20260816, 20260844, 20260801, 20260803, 20260850]


def mean_power(decay: float, horizon: int) -> float:
    return sum(decay**t for t in range(horizon)) / horizon


class TestBudgetDecay:
    def test_registered_roots(self):
        assert budget_decay(0.10, 200) == 0.9500017532803486
        assert budget_decay(0.10, 1000) == 0.9900004319008555
        assert [round(budget_decay(b, 200), 6) for b in (0.35, 0.50, 0.70, 0.95)] == [
            0.986695,
            0.99201,
            0.996178,
            0.99948,
        ]
        assert [round(budget_decay(b, 1000), 6) for b in (0.35, 0.50, 0.70, 0.95)] == [
            0.997343,
            0.998406,
            0.999238,
            0.999896,
        ]

    @pytest.mark.parametrize("horizon", [200, 1000])
    @pytest.mark.parametrize("budget", [0.10, 0.35, 0.50, 0.70, 0.95])
    def test_mean_of_powers_is_the_budget(self, budget, horizon):
        assert mean_power(budget_decay(budget, horizon), horizon) == pytest.approx(budget, abs=1e-13)

    def test_smallest_budget_is_decay_zero(self):
        assert budget_decay(1 / 200, 200) == 0.0

    def test_bad_budget(self):
        with pytest.raises(ValueError, match=r"budget must be in \[1/horizon, 1\) = \[0.001, 1\).*got 1.0"):
            budget_decay(1.0, 1000)
        with pytest.raises(ValueError, match="horizon must be a positive int; got 0"):
            budget_decay(0.5, 0)


class TestRuleOptions:
    def test_conservative_never_flips_the_coin(self):
        relax = relax_for("conservative", 200)
        assert (relax.p_relax, relax.decay, relax.total()) == (0.0, 0.0, 0.0)

    def test_modes_are_p_relax_one(self):
        relax = relax_for("balanced", 1000)
        assert (relax.p_relax, relax.decay) == (1.0, budget_decay(0.5, 1000))

    def test_unknown_mode(self):
        with pytest.raises(ValueError, match="mode must be one of"):
            relax_for("open", 200)

    @pytest.mark.parametrize("task", ["pendulum", "cartpole"])
    def test_calf_rules(self, task):
        for name, acceptance in (("calf", "or"), ("calf_nolock", "or"), ("calf_and", "and")):
            options = rule_options(name, TASKS[task], "guarded")
            assert (options.comparator, options.acceptance, options.value_clip) == ("calf", acceptance, 0.0)
            assert (options.nu, options.seed, options.relax.p_relax) == (NU[task], 0, 1.0)
        assert NU == {"pendulum": 0.015502, "cartpole": 0.050876}

    def test_multicalf_rules(self):
        for name in ("multicalf_paper", "multicalf_relative", "multicalf_paper_lock", "multicalf_relative_lock"):
            options = rule_options(name, TASKS["cartpole"], "high")
            assert (options.improvement, options.acceptance, options.value_clip) == (
                name.split("_")[1],
                "and",
                None,
            )
            assert (options.relax.decay, options.seed, options.commit) == (budget_decay(0.7, 1000), 0, 1)

    def test_registered_rules_and_cells(self):
        assert {name: rule.goal_lock for name, rule in RULES.items()} == {
            "calf": True,
            "multicalf_paper": False,
            "multicalf_relative": False,
            "multicalf_paper_lock": True,
            "multicalf_relative_lock": True,
            "calf_nolock": False,
            "calf_and": True,
        }
        cells = [cell.name for cell in registered_cells()]
        assert len(cells) == len(set(cells)) == 2 * (3 * 6 * 7 + 3 + 1)
        assert list(MODES.values()) == [0.0, 0.10, 0.35, 0.50, 0.70, 0.95]


def in_goal_box(observation, task):
    return _in_box(observation, task.goal_center, task.goal_half_widths)


class TestGoalFlag:
    def test_pendulum_box_is_strict(self):
        obs = torch.tensor([[1.0, 0.0, 0.0], [0.95, 0.0, 0.0], [1.0, -0.0499, -0.2999], [1.0, 0.05, 0.0]])
        assert in_goal_box(obs, TASKS["pendulum"]).flatten().tolist() == [True, False, True, False]

    def test_cartpole_box(self):
        up = [0.0, 0.0, 1.0, 0.0, 0.0]
        obs = torch.tensor(
            [up, [0.29, -0.29, 1.0, 0.04, -0.04], [0.31, 0.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0, 0.05]]
        )
        assert in_goal_box(obs, TASKS["cartpole"]).flatten().tolist() == [True, True, False, False]

    def test_flag_follows_the_observation_each_step(self):
        env = make_trials_env("cartpole", seeds=CARTPOLE_SEEDS)
        rollout = env.rollout(1000, CartPoleSwingUpController(), break_when_any_done=False)
        flags = rollout["next", "in_goal"]
        assert torch.equal(flags, in_goal_box(rollout["next", "observation"], TASKS["cartpole"]))
        assert torch.equal(rollout["in_goal"][:, 1:], flags[:, :-1])  # the policy sees the flag of its state
        assert flags[:, -1].all() and not rollout["in_goal"][:, 0].any()

    def test_wrong_size(self):
        with pytest.raises(ValueError, match="the goal box has 3 coordinates"):
            in_goal_box(torch.zeros(2, 5), TASKS["pendulum"])


class TestTrialsEnv:
    @pytest.mark.parametrize("task", ["pendulum", "cartpole"])
    def test_specs(self, task):
        check_env_specs(make_trials_env(task, seeds=[20260801, 20260802]))

    def test_truncated_at_the_horizon_only(self):
        rollout = make_trials_env("pendulum", seeds=[3]).rollout(200, EnergySwingUpController())
        truncated = rollout["next", "truncated"].flatten()
        assert truncated.tolist() == [False] * 199 + [True]
        assert not rollout["next", "terminated"].any()

    def test_a_trial_shorter_than_the_horizon_is_an_error(self):
        short = dataclasses.replace(TASKS["pendulum"], horizon=201)  # Pendulum-v1 truncates at 200
        with pytest.raises(RuntimeError, match="a trial of Pendulum-v1 ended at step 200 of the horizon 201"):
            run_cell(short, EnergySwingUpController(), acting="fallback", seeds=[0])

    def test_not_a_task(self):
        with pytest.raises(TypeError, match="task must be a ControlTask"):
            task_goal_flag("pendulum")  # type: ignore[arg-type]


class TestComponentsThroughTheRunner:
    """The base and the fallback alone through the runner give run_task_trials' per-trial returns, bit for bit."""

    def test_pendulum_fallback_all_trials(self):
        out = run_cell("pendulum", EnergySwingUpController(), acting="fallback")
        ref = run_task_trials(TASKS["pendulum"], EnergySwingUpController())
        assert np.array_equal(out.returns, ref.returns) and np.array_equal(out.goal, ref.goal)
        assert out.summary()["mean_return"] == -373.282558083171
        assert out.fallback_steps.tolist() == [200] * 100

    def test_pendulum_base_all_trials_is_its_registration(self):
        base = load_components("pendulum", "High")[0]
        out = run_cell("pendulum", base, acting="base")
        ref = run_task_trials(TASKS["pendulum"], base)
        assert np.array_equal(out.returns, ref.returns) and np.array_equal(out.goal, ref.goal)
        assert (out.summary()["mean_return"], out.summary()["goal_rate"]) == (-340.4831950354949, 0.76)

    @pytest.mark.parametrize("stage", ["Low", "Mid"])
    def test_cartpole_base_and_fallback(self, stage):
        base = load_components("cartpole", stage)[0]
        for policy, acting in ((base, "base"), (CartPoleSwingUpController(), "fallback")):
            out = run_cell("cartpole", policy, acting=acting, seeds=CARTPOLE_SEEDS)
            ref = run_task_trials(TASKS["cartpole"], policy, seeds=CARTPOLE_SEEDS)
            assert np.array_equal(out.returns, ref.returns) and np.array_equal(out.goal, ref.goal)

    def test_acting_is_required_for_a_single_policy(self):
        with pytest.raises(ValueError, match="acting names the component"):
            run_cell("pendulum", EnergySwingUpController(), seeds=[1])


class TestCombinedCells:
    def test_conservative_multicalf_is_the_fallback(self):
        components = load_components("cartpole", "Mid")
        ref = run_task_trials(TASKS["cartpole"], CartPoleSwingUpController(), seeds=CARTPOLE_SEEDS)
        for rule in ("multicalf_paper", "calf_and"):
            policy = make_cell_policy(rule, "cartpole", "conservative", components)
            assert isinstance(policy, MultiCALFModule)
            out = run_cell("cartpole", policy, seeds=CARTPOLE_SEEDS)
            assert np.array_equal(out.returns, ref.returns)
            assert out.fallback_steps.tolist() == [1000] * 5

    def test_goal_lock_keeps_the_base_out_of_the_goal(self):
        components = load_components("pendulum", "High")
        policy = make_cell_policy("calf", "pendulum", "almost_open", components)
        env = make_trials_env("pendulum", policy, seeds=range(20260801, 20260811))
        rollout = env.rollout(200, policy, break_when_any_done=False)
        in_goal, use_base = rollout["in_goal"], rollout["multicalf", "use_base"]
        assert in_goal.any() and use_base.any()
        assert not (in_goal & use_base).any()


class TestCellOutcome:
    def test_summary(self):
        out = CellOutcome(
            np.arange(4),
            np.array([-1.0, -2.0, -3.0, -4.0], dtype=np.float32),
            np.array([True, True, False, True]),
            np.array([1, 2, 3, 4]),
            np.zeros(4, dtype=np.int64),
            10,
        )
        summary = out.summary()
        assert summary["mean_return"] == -2.5
        assert summary["ci95"] == 1.96 * np.sqrt(1.25) / 2
        assert (summary["goal_rate"], summary["fallback_share"]) == (0.75, 0.25)
        assert CellOutcome.from_dict(out.to_dict()).to_dict() == out.to_dict()

    def test_tables_say_what_did_not_run(self):
        text = cell_tables(
            {},
            {
                ("pendulum", "Low", "guarded"): {
                    "mean_return": -375.7,
                    "ci95": 48.2,
                    "goal_rate": 1.0,
                    "fallback_share": 0.904,
                }
            },
        )
        assert "| guarded | -375.7 +- 48.2, goal 100%, fb 90.4% | not run | not run | not run |" in text
        assert Cell("pendulum", "Low", "calf", "guarded").name == "pendulum-Low-calf-guarded"


class TestShippedFallbackValues:
    @pytest.mark.parametrize("task", ["pendulum", "cartpole"])
    def test_hash_and_fit(self, task):
        path = ROOT / FALLBACK_VALUES[task]
        assert verify_sha256(path) is True
        payload = read_checkpoint(path, algo="value")
        assert payload["config"]["loss"]["gamma"] == 0.98
        assert payload["fit"]["samples"] == 64 * 8 * TASKS[task].horizon
        assert payload["fit"]["validation_r2"] > 0.95

    def test_known_values(self):
        up = {"pendulum": [1.0, 0.0, 0.0], "cartpole": [0.0, 0.0, 1.0, 0.0, 0.0]}
        down = {"pendulum": [-1.0, 0.0, 0.0], "cartpole": [0.0, 0.0, -1.0, 0.0, 0.0]}
        values = {}
        for task in ("pendulum", "cartpole"):
            value = load_value(ROOT / FALLBACK_VALUES[task])
            obs = torch.tensor([up[task], down[task]])
            with torch.no_grad():
                values[task] = value(TensorDict(observation=obs, batch_size=[2]))["state_value"].flatten().tolist()
        assert values == KNOWN_VALUES


#: The shipped fits at upright and hanging, at rest.
KNOWN_VALUES = {
    "pendulum": [0.006816864013671875, -349.2249450683594],
    "cartpole": [0.3308601379394531, -193.35797119140625],
}
