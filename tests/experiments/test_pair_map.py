"""The map over pairs: one row per cell with the roles it ran with, and its files."""

from __future__ import annotations

import csv

from torchrl_multicalf.experiments.pair_map import COLUMNS, cell_label, pair_table, write_pair_map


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
        "(95% paired bootstrap CI)."
    )
    assert (
        md[4] == "| t1 | p1 | 100.0 | 80.0 | 20.0 | 105.0 | X | +5.0 | [+1.0, +9.0] | 0.5000 | pays | 25% | 0% | 3.0 |"
    )
    assert md[5].startswith("| p1 | t1 |")
    rows = list(csv.DictReader(open(tmp_path / "pairs.csv")))
    assert [r["verdict"] for r in rows] == ["pays", "costs", "inconclusive"]
