"""The files of an evaluation: results.md line by line, results.csv and results.json, the start line, figures."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from torchrl_multicalf import GeometricRelax
from torchrl_multicalf.evaluation.paired_comparison import paired_comparison, recommendation
from torchrl_multicalf.evaluation.report import (
    results_markdown,
    rewrite_tables,
    start_line,
    write_figures,
    write_tables,
)

ROW = {
    "policy": "base",
    "episodes": 3,
    "unfinished": 1,
    "mean_return": 2.0,
    "std_return": 1.0,
    "ci_low": 1.0,
    "ci_high": 3.0,
    "mean_length": 4.0,
    "fall_rate": 2 / 3,
    "returns": [1.0, 2.0, 3.0],
}
MC = {**ROW, "policy": "Multi-CALF", "unfinished": 0, "mean_return": 3.5, "ci_low": 2.25, "ci_high": 4.75}
MC.update(fall_rate=0.0, returns=[2.0, 3.0, 4.0, 5.0], episodes=4)
COMPARISON = {
    "against": "base",
    "pairs": 3,
    "unfinished_pairs": 1,
    "mean_difference": 1.0,
    "ci_low": 0.5,
    "ci_high": 1.5,
    "p_value": 0.25,
    "verdict": "too few episodes",
    "min_pairs": 6,
    "episodes_to_resolve": 6,
}
EXTRA = {"level": 0.95, "max_episode_steps": 5, "base_count_mean": 0.5, "base_count_max": 2, "relax_total": 4.0}


def test_results_markdown():
    assert results_markdown([ROW, MC], [COMPARISON], EXTRA).splitlines() == [
        "| policy | mean return | std | 95% bootstrap CI | mean episode length | falls | episodes |",
        "|---|---|---|---|---|---|---|",
        "| base | 2.0 | 1.0 | [1.0, 3.0] | 4.0 | 67% | 3 |",
        "| Multi-CALF | 3.5 | 1.0 | [2.2, 4.8] | 4.0 | 0% | 4 |",
        "",
        "Unfinished episodes (not ended within the rollout of 5 steps; left out of the means above and of the "
        "paired comparisons below): base 1.",
        "",
        "Paired comparison (same initial states): Multi-CALF - base = 1.0 per episode, 95% bootstrap CI [0.5, 1.5] "
        "(half-width 0.5), sign-flip permutation p = 0.2500 (3 pairs).",
        "",
        "Multi-CALF base actions per episode: mean 0.50, max 2, bound relax.total() = 4.00.",
        "",
        recommendation(COMPARISON, EXTRA),
    ]


def test_without_unfinished_episodes_or_comparisons():
    md = results_markdown([{**ROW, "unfinished": 0}], [], {**EXTRA, "level": 0.9})
    assert md.splitlines() == [
        "| policy | mean return | std | 90% bootstrap CI | mean episode length | falls | episodes |",
        "|---|---|---|---|---|---|---|",
        "| base | 2.0 | 1.0 | [1.0, 3.0] | 4.0 | 67% | 3 |",
        "",
        "",
        "Multi-CALF base actions per episode: mean 0.50, max 2, bound relax.total() = 4.00.",
    ]


def test_write_tables(tmp_path):
    extra = {**EXTRA, "pair": {"base": "a.pt", "alt": "b.pt"}}
    md = write_tables(tmp_path, [ROW, MC], [COMPARISON], extra)
    assert md == (tmp_path / "results.md").read_text() == results_markdown([ROW, MC], [COMPARISON], extra)
    assert (tmp_path / "results.csv").read_text().splitlines() == [
        "policy,episodes,unfinished,mean_return,std_return,ci_low,ci_high,mean_length,fall_rate",
        f"base,3,1,2.0,1.0,1.0,3.0,4.0,{2 / 3}",
        "Multi-CALF,4,0,3.5,1.0,2.25,4.75,4.0,0.0",
    ]
    text = (tmp_path / "results.json").read_text()
    assert text == json.dumps(
        {"rows": [ROW, MC], "comparison": COMPARISON, "comparisons": [COMPARISON], **extra}, indent=2
    )
    write_tables(tmp_path, [ROW], [], EXTRA)
    assert json.loads((tmp_path / "results.json").read_text())["comparison"] is None


def test_start_line():
    components = [("TD3", "base", "checkpoints/hopper-v5/td3.pt"), ("PPO", "alternative", "ppo.pt")]
    settings = {"episodes": 30, "max_episode_steps": 1000, "env": "Hopper-v5", "seed": 0, "out": "outputs/x"}
    assert start_line(components, **settings) == (
        "evaluating TD3 (base, checkpoints/hopper-v5/td3.pt), PPO (alternative, ppo.pt), Multi-CALF on 30 episodes "
        "each of at most 1000 steps (Hopper-v5, env.seed=0; fewer with env.num_envs=N); results go to outputs/x"
    )
    mock = [("base", "base", None), ("alternative", "alternative", None)]
    assert start_line(mock, **settings).startswith("evaluating base, alternative, Multi-CALF on 30 episodes")
    assert start_line([], **settings).startswith("evaluating Multi-CALF on 30 episodes")


def test_write_figures(tmp_path):
    use = torch.tensor([[True, False, True, False], [False, False, False, False]])
    alive = torch.tensor([[True, True, True, False], [True, True, True, True]])
    written = write_figures(tmp_path, [ROW, MC], use, alive, GeometricRelax(0.8, 0.9), torch.rand(2, 4, 3))
    names = ["returns.png", "base_fraction.png", "policy_states.png", "base_count.png"]
    assert written == [tmp_path / n for n in names]
    assert all(p.read_bytes().startswith(b"\x89PNG") for p in written)


class TestRewriteTables:
    """The tables written again from a saved results.json: only the verdicts may change."""

    @staticmethod
    def saved_run(out, *, meaningful):
        base = [-330.0 + 10.0 * (i % 7) for i in range(30)]
        returns = {
            "base": base,
            "alt": [r - 40.0 for r in base],
            "Multi-CALF": [r + 0.08 + 0.01 * (i % 2) for i, r in enumerate(base)],
        }
        rows = [
            {
                "policy": k,
                "episodes": 30,
                "unfinished": 0,
                "mean_return": sum(v) / 30,
                "std_return": 20.0,
                "ci_low": 0.0,
                "ci_high": 0.0,
                "mean_length": 5.0,
                "fall_rate": 0.0,
                "returns": v,
            }
            for k, v in returns.items()
        ]
        eps = {k: {"returns": v, "finished": [True] * 30} for k, v in returns.items()}
        comparisons = [
            paired_comparison(eps["Multi-CALF"], eps[k], k, resamples=500, meaningful=meaningful)
            for k in ("base", "alt")
        ]
        write_tables(out, rows, comparisons, EXTRA)
        return comparisons

    def test_a_verdict_from_before_the_margin_is_judged_again(self, tmp_path):
        before = self.saved_run(tmp_path, meaningful=0.0)  # the old rule: +0.085 on returns of -300 "pays"
        assert [c["verdict"] for c in before] == ["pays", "pays"]
        md, verdicts = rewrite_tables(tmp_path, resamples=500)
        assert verdicts == [("base", "pays", "no meaningful difference"), ("alt", "pays", "pays")]
        saved = json.loads((tmp_path / "results.json").read_text())
        assert saved["comparison"]["verdict"] == "no meaningful difference" and saved["comparison"]["margin"] > 0.085
        assert "**no meaningful difference**" in md.splitlines()[-1]
        assert rewrite_tables(tmp_path, resamples=500)[1][0] == (
            "base",
            "no meaningful difference",
            "no meaningful difference",
        )

    def test_other_statistics_settings_are_refused(self, tmp_path):
        self.saved_run(tmp_path, meaningful=0.0)
        saved = json.loads((tmp_path / "results.json").read_text())
        saved["comparisons"][1]["ci_low"] -= 1.0  # as if the run had bootstrapped otherwise
        (tmp_path / "results.json").write_text(json.dumps(saved))
        with pytest.raises(ValueError, match="Multi-CALF - alt: ci_low .* the run used other statistics settings"):
            rewrite_tables(tmp_path, resamples=500)

    def test_unpaired_episodes_are_refused(self, tmp_path):
        self.saved_run(tmp_path, meaningful=0.1)
        saved = json.loads((tmp_path / "results.json").read_text())
        saved["rows"][0]["unfinished"] = 1
        (tmp_path / "results.json").write_text(json.dumps(saved))
        with pytest.raises(ValueError, match="cannot be paired again"):
            rewrite_tables(tmp_path)


def test_shipped_hopper_run_rerenders_to_its_page(tmp_path):
    shipped = Path(__file__).resolve().parents[2] / "docs" / "results" / "hopper"
    (tmp_path / "results.json").write_text((shipped / "results.json").read_text())
    md, verdicts = rewrite_tables(tmp_path)
    assert md == (shipped / "results.md").read_text()
    assert verdicts == [("TD3", "costs", "costs"), ("PPO", "inconclusive", "inconclusive")]
    assert (tmp_path / "results.json").read_text() == (shipped / "results.json").read_text()
