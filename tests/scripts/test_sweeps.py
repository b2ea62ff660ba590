"""Hydra multirun sweeps (joblib and submitit_local launchers) and scripts/aggregate.py."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "env.name=mock",
    "env.max_episode_steps=20",
    "env.num_envs=3",
    "stats.bootstrap_resamples=100",
    "output.figures=false",
]


def multirun(*overrides: str) -> subprocess.CompletedProcess:
    env = {**os.environ, "RL_WARNINGS": "0"}
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "evaluate.py"), "-m", *TINY, *overrides],
        capture_output=True,
        text=True,
        timeout=600,
        cwd=ROOT,
        env=env,
    )


def load_aggregate():
    spec = importlib.util.spec_from_file_location("aggregate", ROOT / "scripts" / "aggregate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_joblib_grid_with_a_failed_run(tmp_path):
    sweep = tmp_path / "sweep"
    proc = multirun(
        "+sweep=lambda_p_relax", "multicalf.decay=0.5,1.0", "multicalf.p_relax=0.5,0.8", f"hydra.sweep.dir={sweep}"
    )
    assert proc.returncode != 0  # decay=1.0 is not summable: those jobs fail, and Hydra reports it
    assert "decay must be in [0, 1)" in proc.stderr
    aggregate = load_aggregate()
    rows = aggregate.aggregate(sweep)
    status = {(r["multicalf.decay"], r["multicalf.p_relax"]): r["status"] for r in rows}
    assert status == {("0.5", "0.5"): "ok", ("0.5", "0.8"): "ok", ("1.0", "0.5"): "failed", ("1.0", "0.8"): "failed"}
    failed = [r for r in rows if r["status"] == "failed"]
    assert all("Theorem 1" in r["error"] for r in failed)
    md = (sweep / "sweep.md").read_text()
    assert "2 of 4 jobs finished; 2 failed or missing." in md
    assert (sweep / "heatmap_nu=default.png").is_file()
    # idempotent: a second pass writes the same files
    before = {p.name: p.read_bytes() for p in sweep.glob("sweep.*")}
    aggregate.aggregate(sweep)
    assert before == {p.name: p.read_bytes() for p in sweep.glob("sweep.*")}
    # a job whose results vanished is reported as missing, not dropped
    (sweep / "0" / "results.json").unlink()
    rows = aggregate.aggregate(sweep)
    assert [r["status"] for r in rows].count("missing") == 1 and len(rows) == 4


def test_submitit_local_launcher(tmp_path):
    sweep = tmp_path / "sweep"
    proc = multirun(
        "+sweep=lambda_p_relax",
        "hydra/launcher=submitit_local",
        "multicalf.decay=0.5,0.9",
        "multicalf.p_relax=0.5",
        f"hydra.sweep.dir={sweep}",
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Submitit 'local' sweep" in proc.stdout + proc.stderr
    rows = load_aggregate().aggregate(sweep)
    assert [r["status"] for r in rows] == ["ok", "ok"]
    assert [r["multicalf.decay"] for r in rows] == ["0.5", "0.9"]
