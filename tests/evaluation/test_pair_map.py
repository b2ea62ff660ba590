"""The map over pairs: one row per cell with the roles it ran with, and its files."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from torchrl_multicalf.evaluation.pair_map import COLUMNS, cell_label, pair_table, write_pair_map


def job(base, alt, swap, gain, lo, hi, verdict):
    return {
        "agents.base": f"ladder/{base}.pt",
        "agents.alt": f"ladder/{alt}.pt",
        "agents.swap": swap,
        "base_mean_return": 100.0,
        "alt_mean_return": 80.0,
        "mean_return": 100.0 + gain,
        "better": "X",
        "gain": gain,
        "gain_ci_low": lo,
        "gain_ci_high": hi,
        "gain_p": 0.5,
        "verdict": verdict,
        "base_fall_rate": 0.25,
        "alt_fall_rate": 0.0,
        "base_count_mean": 3.0,
        "relax_total": 80.0,
    }


JOBS = [
    job("t1", "p1", False, 5.0, 1.0, 9.0, "pays"),
    job("t1", "p1", True, -5.0, -9.0, -1.0, "costs"),
    job("t2", "p1", False, 0.5, -1.0, 2.0, "inconclusive"),
]


def test_cell_label():
    assert cell_label("a/b/td3_s1_00300000.pt") == "td3_s1_00300000"


def test_pair_table_roles_and_gap():
    rows = pair_table(JOBS)
    assert [(r["base_policy"], r["alt_policy"], r["agents.swap"], r["gap"]) for r in rows] == [
        ("t1", "p1", False, 20.0),
        ("p1", "t1", True, 20.0),
        ("t2", "p1", False, 20.0),
    ]
    assert list(rows[0]) == list(COLUMNS)


def test_write_pair_map(tmp_path):
    written = write_pair_map(JOBS, tmp_path)
    assert [p.name for p in written] == [
        "pairs.csv",
        "pairs.md",
        "pairs_heatmap_swap=False.png",
        "pairs_heatmap_swap=True.png",
        "pairs_scatter.png",
    ]
    md = (tmp_path / "pairs.md").read_text().splitlines()
    assert md[0] == (
        "3 cells: Multi-CALF **pays** against the better component in 1, **costs** in 1, inconclusive in 1 "
        "(95% paired bootstrap CI and sign-flip test, both)."
    )
    assert (
        md[4] == "| t1 | p1 | 100.0 | 80.0 | 20.0 | 105.0 | X | +5.0 | [+1.0, +9.0] | 0.5000 | pays | 25% | 0% | 3.0 |"
    )
    assert md[5].startswith("| p1 | t1 |")
    rows = list(csv.DictReader(open(tmp_path / "pairs.csv")))
    assert [r["verdict"] for r in rows] == ["pays", "costs", "inconclusive"]
    write_pair_map([*JOBS, job("t3", "p1", False, -5.0, -9.0, -1.0, "too few episodes")], tmp_path)
    assert (tmp_path / "pairs.md").read_text().splitlines()[0] == (
        "4 cells: Multi-CALF **pays** against the better component in 1, **costs** in 1, inconclusive in 1, "
        "too few episodes for a verdict in 1 (95% paired bootstrap CI and sign-flip test, both)."
    )


class TestVerdict:
    """A verdict needs the bootstrap CI and the sign-flip test to agree, and enough pairs for p < alpha at all."""

    def test_the_ci_alone_is_not_enough(self):
        from torchrl_multicalf.evaluation.pair_map import verdict

        # tutorial 03's output before: "costs" on 4 pairs whose CI lay below 0, with p = 0.125 in the same table
        assert verdict(-40.0, -5.0, 0.125, 4) == "too few episodes"
        assert verdict(-40.0, -5.0, 0.0625, 5) == "too few episodes"  # 2 / 2**5: still not below 0.05
        assert verdict(-40.0, -5.0, 0.03125, 6) == "costs"  # 6 pairs, all negative: 2 / 2**6
        assert verdict(5.0, 40.0, 0.03125, 6) == "pays"
        assert verdict(5.0, 40.0, 0.06, 30) == "inconclusive"  # the CI excludes 0, the test does not
        assert verdict(-1.0, 40.0, 0.01, 30) == "inconclusive"  # the test rejects, the CI contains 0
        assert verdict(-40.0, -5.0, 0.005, 7, alpha=0.01) == "too few episodes"  # p < 0.01 needs 8 pairs

    def test_min_pairs_is_where_the_exact_test_can_first_reject(self):
        from torchrl_multicalf.evaluation.stats import min_pairs, paired_sign_flip_test

        for alpha in (0.05, 0.01):
            n = min_pairs(alpha)
            ones = [1.0] * n
            assert paired_sign_flip_test(ones, [0.0] * n) < alpha <= paired_sign_flip_test(ones[1:], [0.0] * (n - 1))

    def test_pairs_to_resolve(self):
        from torchrl_multicalf.evaluation.stats import pairs_to_resolve

        # mean 2, s = 30.155 (ddof 1): (1.959964 * 30.155 / 2)**2 = 873.29
        assert pairs_to_resolve([10.0, -30.0, 40.0, -12.0]) == 874
        assert pairs_to_resolve([3.0, 4.0, 5.0]) == 6  # resolved at once: the test's own minimum
        assert pairs_to_resolve([1.0, -1.0]) is None


def test_write_pair_map_leaves_the_callers_backend(tmp_path):
    import subprocess
    import sys

    code = f"""
import matplotlib, sys
matplotlib.use("pdf")
from tests.evaluation.test_pair_map import JOBS
from torchrl_multicalf.evaluation.pair_map import write_pair_map
written = write_pair_map(JOBS, __import__("pathlib").Path({str(tmp_path)!r}))
print(matplotlib.get_backend(), "matplotlib.pyplot" in sys.modules, len(written))
"""
    root = __import__("pathlib").Path(__file__).resolve().parents[2]
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True, cwd=root
    )
    assert proc.stdout.split() == ["pdf", "False", "5"]


class TestRenderOnly:
    """scripts/aggregate.py --render-only: the saved cells judged again, the margin from the cell or a manifest."""

    def test_rejudge_applies_the_current_rule(self):
        from torchrl_multicalf.evaluation.pair_map import rejudge

        cell = {"job": "21", "gain_ci_low": -877.2, "gain_ci_high": -54.3, "gain_p": 0.0528, "episodes": 30.0}
        new = rejudge({**cell, "verdict": "costs"}, 87.3)  # the CI alone said "costs"; p is above 0.05
        assert (new["old_verdict"], new["verdict"], new["gain_margin"]) == ("costs", "inconclusive", 87.3)
        close = {**cell, "gain_ci_low": -2.0, "gain_ci_high": -0.5, "gain_p": 0.001}
        assert rejudge(close, 3.0)["verdict"] == "no meaningful difference"
        assert rejudge(close, 0.0)["verdict"] == "costs"
        with pytest.raises(ValueError, match="depends on the margin"):
            rejudge(close, 2.0, margin_error=0.01)  # 2.01 holds the CI, 1.99 does not

    def test_manifest_margin_takes_the_better_role_and_checks_the_episodes(self):
        from torchrl_multicalf.evaluation.pair_map import manifest_margin, meaningful_margin

        returns = [float(v) for v in range(30)]
        sample_std = float(np.std(returns, ddof=1))
        manifest = [
            {
                "file": "td3_a.pt",
                "eval_return_mean": "14.50",
                "eval_return_std": f"{sample_std:.2f}",
                "eval_episodes": "30",
            },
            {"file": "ppo_b.pt", "eval_return_mean": "3.00", "eval_return_std": "1.00", "eval_episodes": "30"},
        ]
        cell = {"agents.base": "x/td3_a.pt", "agents.alt": "x/ppo_b.pt", "agents.swap": True}
        cell.update(base_mean_return=3.0, alt_mean_return=14.5)  # swapped: PPO acts as the base, TD3 is better
        margin, error = manifest_margin(cell, manifest)
        assert abs(margin - meaningful_margin(returns)) <= error
        with pytest.raises(ValueError, match="not the same episodes"):
            manifest_margin({**cell, "alt_mean_return": 14.6}, manifest)

    def test_shipped_map_is_its_jobs_judged_again(self):
        from pathlib import Path

        from torchrl_multicalf.evaluation.pair_map import manifest_margin, read_pair_jobs, rejudge

        root = Path(__file__).resolve().parents[2]
        shipped = root / "docs" / "results" / "pairs"
        with open(root / "checkpoints" / "hopper-v5" / "ladder" / "manifest.csv", newline="") as f:
            manifest = list(csv.DictReader(f))
        judged = []
        for j in read_pair_jobs(shipped / "jobs.csv"):
            margin, error = manifest_margin(j, manifest)
            judged.append(rejudge(j, margin, margin_error=error))
        changed = [(j["job"], j["old_verdict"], j["verdict"]) for j in judged if j["old_verdict"] != j["verdict"]]
        assert changed == [("21", "costs", "inconclusive")]  # docs/results/verdict_rule.md
        with open(shipped / "pairs.csv", newline="") as f:
            saved = list(csv.DictReader(f))
        assert [(r["verdict"], float(r["gain_margin"])) for r in saved] == [
            (r["verdict"], r["gain_margin"]) for r in pair_table(judged)
        ]


def test_header_counts_no_meaningful_difference(tmp_path):
    write_pair_map([*JOBS, job("t3", "p1", False, 0.1, -0.2, 0.3, "no meaningful difference")], tmp_path)
    assert (tmp_path / "pairs.md").read_text().splitlines()[0] == (
        "4 cells: Multi-CALF **pays** against the better component in 1, **costs** in 1, inconclusive in 1, "
        "no meaningful difference in 1 (95% paired bootstrap CI and sign-flip test, both)."
    )
