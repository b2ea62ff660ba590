"""studies/ladder/run_pairs.py end to end: it lists the pairs and summarizes the evaluated ones."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from studies.ladder.paper_like_pairs import pair_name, paper_like_pairs, read_manifest

ROOT = Path(__file__).resolve().parents[3]
MANIFEST = ROOT / "checkpoints" / "hopper-v5" / "ladder" / "manifest.csv"
SHIPPED = ROOT / "docs" / "results" / "paper_like"


def run(*args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, "-m", "studies.ladder.run_pairs", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env={**os.environ, "RL_WARNINGS": "0"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc


def test_list_prints_the_pairs():
    pairs = paper_like_pairs(read_manifest(MANIFEST))
    lines = run("--list").stdout.splitlines()
    assert lines[-1] == f"{len(pairs)} paper-like pairs"
    t, p = pairs[0]
    assert lines[0] == f"{t['file']} ({t['eval_return_mean']:.1f})  {p['file']} ({p['eval_return_mean']:.1f})"


def test_evaluated_pairs_are_summarized_not_run_again(tmp_path):
    # every pair already has its results.json: the script runs none and writes the shipped summary
    for t, p in paper_like_pairs(read_manifest(MANIFEST)):
        shutil.copytree(SHIPPED / pair_name(t, p), tmp_path / pair_name(t, p))
    proc = run("--out", str(tmp_path), "--cache", str(tmp_path / "cache"))
    assert (tmp_path / "summary.md").read_text() == (SHIPPED / "summary.md").read_text()
    assert proc.stdout.endswith((SHIPPED / "summary.md").read_text() + "\n")
    assert not (tmp_path / "cache").exists()


@pytest.mark.slow
def test_render_only_rewrites_each_pair_and_the_summary_without_running(tmp_path):
    # one pair of the ladder, its results.json as first written (its other comparison "costs" on the CI alone)
    name = "td3_s2_00375000__ppo_s2_00800768"
    rows = [
        r for r in MANIFEST.read_text().splitlines() if r.startswith(("file,", "td3_s2_00375000", "ppo_s2_00800768"))
    ]
    (tmp_path / "manifest.csv").write_text("\n".join(rows) + "\n")
    saved = json.loads((SHIPPED / name / "results.json").read_text())
    saved["comparisons"][1]["verdict"] = "costs"
    (tmp_path / name).mkdir()
    (tmp_path / name / "results.json").write_text(json.dumps(saved, indent=2))
    proc = run("--manifest", str(tmp_path / "manifest.csv"), "--out", str(tmp_path), "--render-only")
    assert f"{name}: Multi-CALF - TD3: costs -> inconclusive" in proc.stdout.splitlines()
    for file in ("results.md", "results.json", "results.csv"):
        assert (tmp_path / name / file).read_text() == (SHIPPED / name / file).read_text()
    line = next(
        r
        for r in (SHIPPED / "summary.md").read_text().splitlines()
        if r.startswith("| td3_s2_00375000, ppo_s2_00800768 |")
    )
    assert line in (tmp_path / "summary.md").read_text().splitlines()
    assert not (tmp_path / "cache").exists()
