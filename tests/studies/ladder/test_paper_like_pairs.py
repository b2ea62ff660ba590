"""The pre-registered paper-like pairs: the pair rule, the settings and the summary beside Table 1, exactly."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

from studies.ladder.paper_like_pairs import (
    PAPER,
    SETTINGS,
    TOLERANCE,
    pair_name,
    paper_like_pairs,
    read_manifest,
    summary_markdown,
    summary_row,
    write_summary,
)

ROOT = Path(__file__).resolve().parents[3]
LADDER = ROOT / "checkpoints" / "hopper-v5" / "ladder"
SHIPPED = ROOT / "docs" / "results" / "paper_like"


def entry(file: str, mean: float) -> dict:
    return {"file": file, "algo": file.split("_")[0], "eval_return_mean": mean}


def test_within_five_percent_ppo_ahead():
    manifest = [
        entry("td3_a.pt", 950.0),  # PPO 1000 ahead by exactly 5%: in
        entry("td3_b.pt", 949.0),  # 5.1% behind: out
        entry("td3_c.pt", 1000.0),  # tied: out (PPO must be ahead)
        entry("td3_d.pt", 1010.0),  # TD3 ahead: out for PPO 1000, in for PPO 1020
        entry("ppo_x.pt", 1000.0),
        entry("ppo_y.pt", 1020.0),
    ]
    pairs = paper_like_pairs(manifest)
    assert [(t["file"], p["file"]) for t, p in pairs] == [
        ("td3_a.pt", "ppo_x.pt"),
        ("td3_c.pt", "ppo_y.pt"),
        ("td3_d.pt", "ppo_y.pt"),
    ]
    assert [(t["file"], p["file"]) for t, p in paper_like_pairs(manifest, tolerance=0.051)][:2] == [
        ("td3_a.pt", "ppo_x.pt"),
        ("td3_b.pt", "ppo_x.pt"),
    ]


def test_the_registered_settings_are_the_papers():
    assert set(SETTINGS) >= {
        "env.num_envs=100",
        "env.seed=1",
        "multicalf.p_relax=0.8",
        "multicalf.decay=0.99",
        "multicalf.nu=0.01",
    }
    assert TOLERANCE == 0.05
    assert PAPER == {"TD3": (1632.0, 6.2), "PPO": (1684.0, 7.1), "Multi-CALF": (1719.0, 54.0)}


def test_shipped_manifest_lists_pairs():
    manifest = read_manifest(LADDER / "manifest.csv")
    assert all(isinstance(r["eval_return_mean"], float) for r in manifest)
    pairs = paper_like_pairs(manifest)
    assert pairs
    for t, p in pairs:
        assert t["eval_return_mean"] < p["eval_return_mean"] <= t["eval_return_mean"] / 0.95


def test_pair_name():
    assert pair_name({"file": "td3_s1_00325000.pt"}, {"file": "ppo_s2_00401408.pt"}) == (
        "td3_s1_00325000__ppo_s2_00401408"
    )


def test_summary_row_of_a_shipped_pair():
    t = {"file": "td3_s1_00325000.pt", "eval_return_mean": 1.0}
    p = {"file": "ppo_s2_00401408.pt", "eval_return_mean": 2.0}
    data = json.loads((SHIPPED / pair_name(t, p) / "results.json").read_text())
    row = summary_row(t, p, data)
    by = {r["policy"]: r for r in data["rows"]}
    assert list(row)[:4] == ["td3", "ppo", "selection_td3", "selection_ppo"]
    assert (row["TD3_mean"], row["PPO_std"], row["Multi-CALF_falls"]) == (
        by["TD3"]["mean_return"],
        by["PPO"]["std_return"],
        by["Multi-CALF"]["fall_rate"],
    )
    assert (row["better"], row["gain"], row["gain_p"], row["verdict"]) == (
        "PPO",
        -361.9543762207031,
        0.0007799922000779992,
        "costs",
    )
    assert row["episodes"] == 100


def test_summary_markdown_of_one_pair():
    policy = {"mean": 1700.0, "std": 5.0, "ci_low": 1690.0, "ci_high": 1710.0, "falls": 0.25}
    row = {
        "td3": "td3_a.pt",
        "ppo": "ppo_b.pt",
        "selection_td3": 1650.4,
        "selection_ppo": 1690.6,
        **{f"{k}_{s}": v for k in ("TD3", "PPO", "Multi-CALF") for s, v in policy.items()},
        "better": "PPO",
        "gain": -12.34,
        "gain_ci_low": -20.0,
        "gain_ci_high": -4.5,
        "gain_p": 0.001,
        "verdict": "costs",
        "base_count_mean": 3.25,
        "relax_total": 80.0,
        "episodes": 100,
    }
    assert summary_markdown([row]).splitlines() == [
        "| pair (TD3 base, PPO alternative) | selected at (TD3, PPO) | TD3 | PPO | Multi-CALF | better | "
        "Multi-CALF - better [95% CI] | p | verdict | base actions / budget |",
        "|---|---|---|---|---|---|---|---|---|---|",
        "| paper, Table 1 | - | 1632 +/- 6.2 | 1684 +/- 7.1 | 1719 +/- 54 | PPO | +35 (no CI given) | - | - | - |",
        "| td3_a, ppo_b | 1650, 1691 | 1700 +/- 5 (25% fall) | 1700 +/- 5 (25% fall) | 1700 +/- 5 (25% fall) | PPO "
        "| -12.3 [-20.0, -4.5] | 0.0010 | costs | 3.2 / 80 |",
        "",
        "1 paper-like pairs, 100 episodes each (env seed 1): Multi-CALF pays against the better component in 0, "
        "costs in 1, inconclusive in 0.",
    ]


def test_write_summary_reproduces_the_shipped_summary(tmp_path):
    pairs = paper_like_pairs(read_manifest(LADDER / "manifest.csv"))
    for t, p in pairs:
        shutil.copytree(SHIPPED / pair_name(t, p), tmp_path / pair_name(t, p))
    md = write_summary(pairs, tmp_path)
    assert md == (tmp_path / "summary.md").read_text() == (SHIPPED / "summary.md").read_text()
    assert (tmp_path / "summary.csv").read_bytes() == (SHIPPED / "summary.csv").read_bytes()
