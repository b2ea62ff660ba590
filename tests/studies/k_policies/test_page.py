"""The K-candidates study's tables: the shipped tables are rebuilt from the shipped episodes, exactly."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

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


def test_render_only_writes_the_tables_from_the_saved_json(tmp_path, monkeypatch):
    from studies.k_policies.run import main

    monkeypatch.setattr("torch.set_num_threads", lambda n: None)  # the runner's, not the test process's
    for task in ("linear", "pendulum"):
        (tmp_path / f"{task}.json").write_text((RESULTS / f"{task}.json").read_text())
    assert main(["--out", str(tmp_path), "--render-only", "--only", "linear"]) == 0
    assert main(["--out", str(tmp_path), "--render-only", "--only", "pendulum"]) == 0
    for task in ("linear", "pendulum"):
        assert (tmp_path / f"{task}.md").read_text() == (RESULTS / f"{task}.md").read_text()


def test_render_only_judges_hopper_by_the_current_rule(tmp_path):
    from studies.k_policies.run import render

    best = {"returns": [3000.0 + 10.0 * (i % 5) for i in range(30)], "falls": [False] * 30}
    # K = 1 beats the best single by 0.1 per episode in every episode: significant, not meaningful (margin 1.4)
    run = {"returns": [r + 0.1 for r in best["returns"]], "falls": [False] * 30, "base_count": [1] * 30}
    run["choice_share"] = [0.1, 0.9]
    saved = {"singles": {"td3": best}, "runs": [{"comparator": "relative", "K": 1, **run}], "best": "td3"}
    (tmp_path / "hopper.json").write_text(json.dumps(saved))
    md = render(tmp_path, "hopper")
    assert md == (tmp_path / "hopper.md").read_text()
    assert "| relative | 1 | 3020.1 | 0% | +0.1 [+0.1, +0.1], < 0.0001 | no meaningful difference | - |" in md
    (tmp_path / "hopper.json").write_text(json.dumps({**saved, "best": "ppo"}))
    with pytest.raises(ValueError, match="the best single policy is td3, saved as ppo"):
        render(tmp_path, "hopper")


@pytest.mark.slow
def test_render_only_rebuilds_the_shipped_hopper_page(tmp_path):
    from studies.k_policies.run import render

    (tmp_path / "hopper.json").write_text((RESULTS / "hopper.json").read_text())
    assert render(tmp_path, "hopper") == (RESULTS / "hopper.md").read_text()
