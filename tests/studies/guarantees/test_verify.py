"""The guarantee checks at CI size (64 episodes of the linear system)."""

from __future__ import annotations

import json
import re

import pytest


def test_linear_system_guarantees(tmp_path, script_runner):
    script_runner(
        "studies.guarantees.verify",
        "env.num_envs=64",
        "env.horizon=600",
        "multicalf.decay=0.9",
        "output.figures=false",
        f"hydra.run.dir={tmp_path}",
    )
    report = json.loads((tmp_path / "report.json").read_text())
    res = report["results"]
    # Theorem 1: Multi-CALF reaches G as the alternative does (eps = 0 here: bounded noise); the base alone does not
    assert res["alternative alone"]["reached_G"] == 64
    assert res["Multi-CALF (guard off)"]["reached_G"] == 64
    assert res["Multi-CALF (guard on)"]["reached_G"] == 64
    assert res["base alone"]["reached_G"] == 0
    # finitely many base actions, on average below sum_t rho_t (= 8 for p_relax 0.8, lambda 0.9)
    for name in ("Multi-CALF (guard off)", "Multi-CALF (guard on)"):
        assert res[name]["base_count_mean"] <= report["relax_total"]
        assert res[name]["last_base_step_max"] < 600
    # Theorem 2 (C1): the closed-form overshoot bound holds in every episode with the guard on
    assert report["overshoot"]["violations"] == 0
    # Corollary 1: the observed reaching-time CDF lies above the bound at every multiple of tau_f
    for row in report["corollary1"]:
        assert row["observed"] >= row["bound"] - 1e-12
        assert row["survival"] >= row["bound"] - 1e-12
    # the mechanism: P(no base action from t on) >= prod_{k>=t} (1 - rho_k), up to sampling error
    # (64 episodes: a 4-sigma binomial margin, false-failure rate < 1e-4 per row)
    for row in report["no_base_after"]:
        p = row["survival"]
        assert row["observed"] >= p - 4 * (p * (1 - p) / 64) ** 0.5 - 1e-12


def test_pendulum_guarantees(tmp_path, script_runner):
    script_runner("studies.guarantees.verify", "task=pendulum", "pendulum.num_envs=32", f"hydra.run.dir={tmp_path}")
    report = json.loads((tmp_path / "report.json").read_text())
    res = report["results"]
    # the energy controller reaches the goal box from every tested start of Pendulum-v1's distribution
    assert res["alternative alone"]["reached_G"] == 32
    # the briefly trained TD3 base reaches it too, faster and with a better return than the alternative
    assert res["TD3 base alone"]["reached_G"] == 32
    assert res["TD3 base alone"]["reaching_time_median"] < res["alternative alone"]["reaching_time_median"]
    assert res["TD3 base alone"]["return_200_mean"] > res["alternative alone"]["return_200_mean"]
    assert res["bad base alone"]["reached_G"] == 0  # the bad base never does
    for guard in ("off", "on"):
        with_td3 = res[f"Multi-CALF, TD3 base (guard {guard})"]
        assert with_td3["reached_G"] == 32
        # the combination earns more than the alternative alone: the base's actions are used, not only tolerated
        assert with_td3["return_200_mean"] > res["alternative alone"]["return_200_mean"]
        with_bad = res[f"Multi-CALF, bad base (guard {guard})"]
        # the guarantee is asymptotic; within 400 steps the bad base still delays about 2% of the episodes
        # (5/256 in docs/results/guarantees.md), so allow 3 misses: P(>= 4 | Poisson(0.63)) < 3e-3
        assert with_bad["reached_G"] >= 29
        for r in (with_td3, with_bad):
            # one-sided: the mean of 32 counts stays below sum_t rho_t = 80 (it is about 30-60 here)
            assert 0 < r["base_count_mean"] <= report["relax_total"]  # > 0: the base did act


def test_pendulum_rejects_unknown_base(tmp_path, script_runner):
    expected = "pendulum.bases: expected entries from ['td3', 'bad']; got 'sac'"
    with pytest.raises(AssertionError, match=re.escape(expected)):
        script_runner("studies.guarantees.verify", "task=pendulum", "pendulum.bases=[sac]", f"hydra.run.dir={tmp_path}")
