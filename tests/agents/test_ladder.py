"""The shipped checkpoint ladder: every manifest row is a verified, loadable, weights-only file."""

from __future__ import annotations

import csv
from pathlib import Path

import torch

from torchrl_multicalf.agents.checkpoint import read_checkpoint, verify_sha256
from torchrl_multicalf.agents.loaders import load_ppo, load_td3

LADDER = Path(__file__).resolve().parents[2] / "checkpoints" / "hopper-v5" / "ladder"
COLUMNS = ["file", "algo", "seed", "frames", "eval_return_mean", "eval_return_std", "eval_episodes"]


def manifest() -> list[dict]:
    with open(LADDER / "manifest.csv") as f:
        reader = csv.DictReader(f)
        assert reader.fieldnames == COLUMNS
        return list(reader)


def test_manifest_lists_exactly_the_files_and_their_hashes():
    rows = manifest()
    files = sorted(p.name for p in LADDER.glob("*.pt"))
    assert sorted(r["file"] for r in rows) == files
    sums = [line.split()[1] for line in (LADDER / "SHA256SUMS").read_text().splitlines()]
    assert sorted(sums) == files
    for name in files:
        assert verify_sha256(LADDER / name) is True


def test_rows_match_their_files_and_load_weights_only():
    for row in manifest():
        path = LADDER / row["file"]
        payload = read_checkpoint(path, algo=row["algo"], env_id="Hopper-v5", obs_dim=11, action_dim=3)
        assert "train_state" not in payload
        assert payload["frames"] == int(row["frames"])
        assert payload["config"]["env"]["seed"] == int(row["seed"])
        assert row["file"] == f"{row['algo']}_s{row['seed']}_{int(row['frames']):08d}.pt"
        assert int(row["eval_episodes"]) == 30
        assert float(row["eval_return_std"]) >= 0.0
        actor, value = (load_td3 if row["algo"] == "td3" else load_ppo)(path)
        assert actor is not None and value is not None
        assert isinstance(torch.load(path, weights_only=True), dict)


def test_ladder_stays_under_40_mb():
    assert sum(p.stat().st_size for p in LADDER.iterdir()) < 40 * 2**20
