"""The critics-or-rule study's statistics: the verdict with the minimum meaningful difference, the tables from the
saved per-arm episodes (``python -m studies.critics_or_rule.run --table``)."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from studies.critics_or_rule.arms import compare
from studies.critics_or_rule.run import table

RESULTS = Path(__file__).resolve().parents[3] / "docs" / "results" / "critics_or_rule"


def test_compare_judges_by_the_current_rule():
    better = [3000.0 + 10.0 * (i % 5) for i in range(30)]  # population std 14.1: margin 1.41
    gain = compare([r + 0.5 for r in better], better)
    assert (gain["gain"], gain["verdict"]) == (0.5, "no meaningful difference")
    assert gain["margin"] == pytest.approx(1.414, abs=1e-3)
    assert compare([r + 0.5 for r in better], better, meaningful=0.0)["verdict"] == "pays"  # the registered rule
    assert compare([r + 5.0 for r in better], better)["verdict"] == "pays"
    assert compare([r - 5.0 for r in better], better)["verdict"] == "costs"


def test_table_rebuilds_the_shipped_summaries(tmp_path):
    # the shipped per-arm JSON files, no rollout: the pages as re-rendered under the current rule
    shutil.copytree(RESULTS / "confirm", tmp_path / "confirm")
    assert table(tmp_path / "confirm") == (RESULTS / "confirm" / "summary.md").read_text()


@pytest.mark.slow
def test_table_rebuilds_the_shipped_summary_and_its_one_changed_verdict():
    md = table(RESULTS)
    assert md == (RESULTS / "summary.md").read_text()
    oracle = md.splitlines()[4]  # the first stable pair: PPO's return is the higher in every episode
    assert oracle.startswith("|  | oracle (per episode) |") and oracle.endswith("| no meaningful difference | - |")
