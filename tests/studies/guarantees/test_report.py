"""The guarantee checks run end to end at a small size: what the reports hold, line by line, and their files."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from studies.guarantees.checks import CONFIG
from studies.guarantees.report import (
    plot_base_count,
    plot_goal_distance,
    verify_linear,
    verify_pendulum,
)
from torchrl_multicalf import GeometricRelax

ROOT = Path(__file__).resolve().parents[3]
POLICIES = ["base alone", "alternative alone", "Multi-CALF (guard off)", "Multi-CALF (guard on)"]


@pytest.fixture
def cfg():
    return OmegaConf.load(CONFIG)


def test_verify_linear(cfg, tmp_path):
    cfg.env.num_envs, cfg.env.horizon, cfg.check.multiples = 16, 300, 5
    report, md = verify_linear(cfg, tmp_path)
    assert json.loads((tmp_path / "report.json").read_text()) == report
    assert (tmp_path / "report.md").read_text() == md
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        "base_count.png",
        "goal_distance.png",
        "reaching_time_cdf.png",
        "report.json",
        "report.md",
    ]
    assert list(report) == ["results", "corollary1", "no_base_after", "overshoot", "relax_total"]
    assert list(report["results"]) == POLICIES
    assert [r["reached_G"] for r in report["results"].values()] == [0, 16, 16, 16]
    assert report["relax_total"] == pytest.approx(80.0)
    relax = GeometricRelax(0.8, 0.99)
    assert [(r["t"], r["bound"], r["survival"]) for r in report["corollary1"]] == [
        (m, relax.corollary1_bound(m), relax.survival(m)) for m in range(1, 6)
    ]
    assert [r["t"] for r in report["no_base_after"]] == [0, 1, 2, 5, 10, 20, 50, 100, 200]
    assert report["overshoot"]["violations"] == 0
    lines = md.splitlines()
    assert lines[:2] == [
        "| policy | reached G | rate | 95% Clopper-Pearson | mean max d_G | base actions mean / p99 / max "
        "| last base step (max) |",
        "|---|---|---|---|---|---|---|",
    ]
    assert lines[2].startswith("| base alone | 0/16 | 0.000 | [0.000, 0.206] |") and lines[2].endswith("| - | - |")
    assert lines[7] == "relax.total() = 80.0"
    assert len(lines) == 6 + 2 + 3 + 5 + 3 + 9 + 2  # policies, budget, Corollary 1, no base action after t, overshoot
    overshoot = report["overshoot"]
    assert lines[-1] == (
        f"Overshoot (guard on): max_t d_G vs delta(d0): 0 violations in 16 episodes; max d/delta = "
        f"{overshoot['max_ratio']:.3f}, mean {overshoot['mean_ratio']:.3f}; tau_f ranges "
        f"{overshoot['tau_f_min']}..{overshoot['tau_f_max']} steps."
    )
    # the same config gives the same report
    cfg.output.figures = False
    (tmp_path / "again").mkdir()
    assert verify_linear(cfg, tmp_path / "again") == (report, md)
    assert not list((tmp_path / "again").glob("*.png"))


def test_verify_pendulum(cfg, tmp_path):
    cfg.pendulum.bases, cfg.pendulum.num_envs, cfg.pendulum.horizon = ["bad"], 4, 30
    report, md = verify_pendulum(cfg, tmp_path, ROOT)
    assert json.loads((tmp_path / "report.json").read_text()) == report
    assert (tmp_path / "report.md").read_text() == md
    assert sorted(p.name for p in tmp_path.glob("*.png")) == [
        "base_count_bad.png",
        "base_count_bad_guard.png",
        "goal_distance_bad.png",
        "goal_distance_bad_guard.png",
    ]
    names = [
        "alternative alone",
        "bad base alone",
        "Multi-CALF, bad base (guard off)",
        "Multi-CALF, bad base (guard on)",
    ]
    assert (report["task"], list(report["results"])) == ("pendulum", names)
    for r in report["results"].values():
        assert r["episodes"] == 4
        assert {"return_200_mean", "return_200_std", "reaching_time_median", "reaching_time_max"} <= set(r)
        assert "reaching_time_d_star" not in r  # the per-episode lists stay out of report.json
    assert "base_count_mean" not in report["results"]["bad base alone"]
    assert "base_count_mean" in report["results"]["Multi-CALF, bad base (guard on)"]
    lines = md.splitlines()
    assert len(lines) == 2 + 4 + 2 and lines[-1] == "relax.total() = 80.0"
    bad = report["results"]["bad base alone"]
    assert lines[3] == (
        f"| bad base alone | {bad['reached_G']}/4 | {bad['rate']:.3f} | [{bad['ci_low']:.3f}, {bad['ci_high']:.3f}] "
        f"| {bad['reaching_time_median']:.0f} / {bad['reaching_time_max']} | - "
        f"| {bad['return_200_mean']:.1f} +/- {bad['return_200_std']:.1f} |"
    )


def test_plots(tmp_path):
    plot_goal_distance(tmp_path / "d.png", torch.rand(8, 11), torch.rand(8, 10) > 0.5, 10, "title")
    plot_base_count(tmp_path / "c.png", [0, 1, 5], GeometricRelax(0.8, 0.9), "guard on")
    assert all((tmp_path / n).read_bytes().startswith(b"\x89PNG") for n in ("d.png", "c.png"))
