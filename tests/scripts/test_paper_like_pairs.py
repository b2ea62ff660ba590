"""scripts/ladder/paper_like_pairs.py: the pre-registered pair rule, exactly."""

from __future__ import annotations

import importlib.util
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def load_script():
    path = ROOT / "scripts" / "ladder" / "paper_like_pairs.py"
    spec = importlib.util.spec_from_file_location("paper_like_pairs", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def entry(file: str, mean: float) -> dict:
    return {"file": file, "algo": file.split("_")[0], "eval_return_mean": mean}


def test_within_five_percent_ppo_ahead():
    script = load_script()
    manifest = [
        entry("td3_a.pt", 950.0),  # PPO 1000 ahead by exactly 5%: in
        entry("td3_b.pt", 949.0),  # 5.1% behind: out
        entry("td3_c.pt", 1000.0),  # tied: out (PPO must be ahead)
        entry("td3_d.pt", 1010.0),  # TD3 ahead: out for PPO 1000, in for PPO 1020
        entry("ppo_x.pt", 1000.0),
        entry("ppo_y.pt", 1020.0),
    ]
    pairs = script.paper_like_pairs(manifest)
    assert [(t["file"], p["file"]) for t, p in pairs] == [
        ("td3_a.pt", "ppo_x.pt"),
        ("td3_c.pt", "ppo_y.pt"),
        ("td3_d.pt", "ppo_y.pt"),
    ]


def test_the_registered_settings_are_the_papers():
    script = load_script()
    assert set(script.SETTINGS) >= {
        "env.num_envs=100",
        "env.seed=1",
        "multicalf.p_relax=0.8",
        "multicalf.decay=0.99",
        "multicalf.nu=0.01",
    }
    assert script.TOLERANCE == 0.05


def test_shipped_manifest_lists_pairs():
    script = load_script()
    manifest = script.read_manifest(ROOT / "checkpoints" / "hopper-v5" / "ladder" / "manifest.csv")
    for t, p in script.paper_like_pairs(manifest):
        assert t["eval_return_mean"] < p["eval_return_mean"] <= t["eval_return_mean"] / 0.95
