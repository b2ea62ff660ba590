"""The K-candidates study's tables: the shipped tables are rebuilt from the shipped episodes, exactly."""

from __future__ import annotations

import json
from pathlib import Path

from studies.k_policies.page import goal_rates_markdown, hopper_markdown
from torchrl_multicalf import GeometricRelax

RESULTS = Path(__file__).resolve().parents[3] / "docs" / "results" / "k_policies"


def test_hopper_tables_rebuild_the_shipped_page():
    shipped = json.loads((RESULTS / "hopper.json").read_text())
    keys = ("returns", "falls", "base_count", "choice_share")
    runs = {(r["comparator"], r["K"]): {k: r[k] for k in keys} for r in shipped["runs"]}
    md = (RESULTS / "hopper.md").read_text()
    header = md.splitlines()[0]
    budget = GeometricRelax(p_relax=0.8, decay=0.99).total()
    rebuilt, best, rows = hopper_markdown(shipped["singles"], runs, header=header, budget=budget)
    assert rebuilt == md
    assert best == shipped["best"]
    assert [(r["comparator"], r["K"], r["vs_best"]) for r in rows] == [
        (r["comparator"], r["K"], r["vs_best"]) for r in shipped["runs"]
    ]


def test_goal_rate_tables_rebuild_the_shipped_pages():
    for task in ("linear", "pendulum"):
        rows = json.loads((RESULTS / f"{task}.json").read_text())
        assert goal_rates_markdown(rows) == (RESULTS / f"{task}.md").read_text()
