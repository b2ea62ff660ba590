"""Hydra multirun sweeps (joblib, submitit_local and Ray launchers) and scripts/aggregate.py end to end."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from torchrl_multicalf.evaluation.aggregation import aggregate

from ..evaluation.test_aggregation import fake_job, fake_multirun_yaml
from .conftest import run_in_test_process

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


def run_aggregate(*args: str) -> subprocess.CompletedProcess:
    """scripts/aggregate.py in the test's process (see tests/scripts/conftest.py)."""
    return run_in_test_process("aggregate.py", *args)


def test_joblib_grid_with_a_failed_run(tmp_path):
    sweep = tmp_path / "sweep"
    proc = multirun(
        "+sweep=lambda_p_relax", "multicalf.decay=0.5,1.0", "multicalf.p_relax=0.5,0.8", f"hydra.sweep.dir={sweep}"
    )
    assert proc.returncode != 0  # decay=1.0 is not summable: those jobs fail, and Hydra reports it
    assert "decay must be in [0, 1)" in proc.stderr
    # the joblib workers log each job's table or error to the console, labelled with its overrides
    assert proc.stdout.count("][INFO] - overrides: multicalf.decay=0.5 multicalf.p_relax=") == 2
    assert proc.stdout.count("][ERROR] - evaluation failed (overrides: multicalf.decay=1.0 multicalf.p_relax=") == 2
    result = aggregate(sweep)
    status = {(j["multicalf.decay"], j["multicalf.p_relax"]): j["status"] for j in result.jobs}
    assert status == {(0.5, 0.5): "ok", (0.5, 0.8): "ok", (1.0, 0.5): "failed", (1.0, 0.8): "failed"}
    assert {j["multicalf.nu"] for j in result.jobs} == {0.01}  # not swept: the value conf/evaluate.yaml gave
    failed = [j for j in result.jobs if j["status"] == "failed"]
    assert all("Theorem 1" in j["error"] for j in failed)
    md = (sweep / "sweep.md").read_text()
    assert "2 of 4 jobs finished; 2 failed or left no result." in md
    assert (sweep / "heatmap_nu=0.01.png").is_file()
    # each job's log holds its overrides and its table (or its error)
    log = (sweep / "0" / "evaluate.log").read_text()
    assert "multicalf.decay=0.5 multicalf.p_relax=0.5" in log
    assert "| Multi-CALF |" in log
    failed_log = (sweep / "2" / "evaluate.log").read_text()
    assert "evaluation failed" in failed_log and "multicalf.decay=1.0 multicalf.p_relax=0.5" in failed_log
    assert "Theorem 1" in failed_log
    # idempotent: a second pass writes the same files
    before = {p.name: p.read_bytes() for p in sweep.glob("*.*") if p.suffix in (".md", ".csv", ".json")}
    aggregate(sweep)
    assert before == {p.name: p.read_bytes() for p in sweep.glob("*.*") if p.suffix in (".md", ".csv", ".json")}
    # the command line exits with status 1 and names the failed jobs
    cli = run_aggregate(str(sweep))
    assert cli.returncode == 1
    assert "error: 2 of 4 jobs failed or left no result:" in cli.stderr
    assert "job 2 (" in cli.stderr and "job 3 (" in cli.stderr and "job 0 (" not in cli.stderr
    # a job whose results vanished is reported as having no result, not dropped
    (sweep / "0" / "results.json").unlink()
    result = aggregate(sweep)
    assert [j["status"] for j in result.jobs].count("no result") == 1 and len(result.jobs) == 4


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
    result = aggregate(sweep)
    assert [j["status"] for j in result.jobs] == ["ok", "ok"]
    assert [j["multicalf.decay"] for j in result.jobs] == [0.5, 0.9]
    assert run_aggregate(str(sweep)).returncode == 0


def _job_results(sweep: Path) -> list[dict]:
    """Each job's ``results.json``, in job order (they hold no paths or timings for the mock env)."""
    jobs = sorted((p for p in sweep.iterdir() if p.name.isdigit()), key=lambda p: int(p.name))
    return [json.loads((job / "results.json").read_text()) for job in jobs]


def test_ray_launcher_gives_the_joblib_results(tmp_path):
    # conf/hydra/launcher/ray_cluster.yaml with address null: the plugin starts a local Ray instance in the
    # driver, as `hydra.launcher.ray.init.address=auto` joins one started by `ray start` (docs/sweeps.md)
    pytest.importorskip("hydra_plugins.hydra_ray_launcher", reason="the ray extra: pip install -e '.[ray]'")
    sweeps = {"ray": tmp_path / "ray", "joblib": tmp_path / "joblib"}
    grid = ("multicalf.p_relax=0.5,0.8", "multicalf.seed=3")
    ray = multirun(
        *grid,
        "hydra/launcher=ray_cluster",
        "+hydra.launcher.ray.init.num_cpus=2",
        "+hydra.launcher.ray.init.include_dashboard=false",
        f"hydra.sweep.dir={sweeps['ray']}",
    )
    assert ray.returncode == 0, ray.stderr[-3000:]
    joblib = multirun(*grid, "hydra/launcher=local", f"hydra.sweep.dir={sweeps['joblib']}")
    assert joblib.returncode == 0, joblib.stderr[-3000:]
    on_ray, on_joblib = _job_results(sweeps["ray"]), _job_results(sweeps["joblib"])
    assert len(on_ray) == 2 and on_ray == on_joblib
    assert [r["config"]["p_relax"] for r in on_ray] == [0.5, 0.8]
    assert run_aggregate(str(sweeps["ray"])).returncode == 0
    assert [j["status"] for j in aggregate(sweeps["ray"]).jobs] == ["ok", "ok"]


class TestAggregateCommandLine:
    """scripts/aggregate.py: prints sweep.md, writes where --out says, exits 1 naming the unfinished jobs."""

    def test_cli_exit_status(self, tmp_path):
        fake_job(tmp_path, 0, ["multicalf.decay=0.5"], mean_return=1.0)
        fake_job(tmp_path, 1, ["multicalf.decay=0.9"], error="ValueError: bad")
        proc = run_aggregate(str(tmp_path))
        assert proc.returncode == 1
        assert "job 1 (multicalf.decay=0.9): failed: ValueError: bad" in proc.stderr
        assert "1 of 2 jobs finished; 1 failed or left no result." in proc.stdout

    def test_replicate_keys_and_out_options(self, tmp_path):
        for num, (ckpt, value) in enumerate([("a.pt", 2.0), ("b.pt", 4.0)]):
            fake_job(tmp_path, num, [f"agents.base={ckpt}"], mean_return=value)
        proc = run_aggregate(str(tmp_path), "--replicate-keys", "agents.base", "--out", str(tmp_path / "out"))
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert proc.stdout == (tmp_path / "out" / "sweep.md").read_text() + "\n"
        groups = json.loads((tmp_path / "out" / "sweep.json").read_text())["groups"]
        assert [(g["n"], g["mean_return"]) for g in groups] == [(2, 3.0)]
        assert proc.stderr == ""

    def test_failed_and_missing_jobs_exit_non_zero(self, tmp_path):
        fake_multirun_yaml(tmp_path, ["multicalf.decay=0.5,0.9,0.95,0.99"])
        fake_job(tmp_path, 0, ["multicalf.decay=0.5"], mean_return=1.0)
        fake_job(tmp_path, 1, ["multicalf.decay=0.9"], error="RuntimeError: the env crashed")
        fake_job(tmp_path, 2, ["multicalf.decay=0.95"])  # killed: no results.json, no error.txt
        proc = run_aggregate(str(tmp_path))
        assert proc.returncode == 1
        assert proc.stderr.splitlines() == [
            "error: 3 of 4 jobs failed or left no result:",
            "  job 1 (multicalf.decay=0.9): failed: RuntimeError: the env crashed",
            "  job 2 (multicalf.decay=0.95): no result: "
            "the job left no results.json (crashed, killed or still running)",
            "  job #3 (multicalf.decay=0.99): not started: job of the sweep (multirun.yaml) without a folder",
        ]


class TestRenderOnly:
    """scripts/aggregate.py --render-only: the shipped map written again from its jobs.csv under the current rule."""

    def test_shipped_map_from_its_jobs(self, tmp_path):
        shipped = ROOT / "docs" / "results" / "pairs"
        (tmp_path / "jobs.csv").write_text((shipped / "jobs.csv").read_text())
        manifest = ROOT / "checkpoints" / "hopper-v5" / "ladder" / "manifest.csv"
        proc = run_aggregate(str(tmp_path), "--render-only", "--manifest", str(manifest))
        assert proc.returncode == 0, proc.stderr[-3000:]
        assert proc.stdout.startswith("job 21 (") and " costs -> inconclusive: -464.6 [-877.2, -54.3]" in proc.stdout
        for name in ("pairs.md", "pairs.csv"):
            assert (tmp_path / name).read_text() == (shipped / name).read_text()
        assert sorted(p.name for p in tmp_path.glob("*.png")) == [
            "pairs_heatmap_swap=False.png",
            "pairs_heatmap_swap=True.png",
            "pairs_scatter.png",
        ]
        assert (tmp_path / "jobs.csv").read_text() == (shipped / "jobs.csv").read_text()  # the record, untouched

    def test_a_cell_without_its_margin_needs_a_manifest(self, tmp_path):
        (tmp_path / "jobs.csv").write_text(
            "job,status,agents.base,agents.alt,agents.swap,gain,gain_ci_low,gain_ci_high,gain_p,episodes,verdict\n"
            "0,ok,a.pt,b.pt,False,-2.0,-3.0,-1.0,0.01,30,costs\n"
        )
        proc = run_aggregate(str(tmp_path), "--render-only")
        assert proc.returncode == 2
        assert "job 0 has no gain_margin: give --manifest" in proc.stderr


class TestPairMap:
    """A sweep over pairs (agents.base x agents.alt x agents.swap) gets the map instead of lambda x p_relax heatmaps."""

    def test_mock_sweep_over_pairs(self, tmp_path):
        sweep = tmp_path / "pairs"
        proc = multirun(
            "agents.base=a.pt,b.pt", "agents.alt=c.pt", "agents.swap=false,true", f"hydra.sweep.dir={sweep}"
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        result = aggregate(sweep)
        assert [j["status"] for j in result.jobs] == ["ok"] * 4
        rows = list(csv.DictReader(open(sweep / "pairs.csv")))
        # the cells in job order, with the roles each ran with (swap exchanges the labels)
        assert [(r["base_policy"], r["alt_policy"], r["agents.swap"]) for r in rows] == [
            ("a", "c", "False"),
            ("c", "a", "True"),
            ("b", "c", "False"),
            ("c", "b", "True"),
        ]
        first = json.loads((sweep / "0" / "results.json").read_text())
        best = first["comparison"]
        assert rows[0]["gain"] == str(best["mean_difference"])
        assert rows[0]["verdict"] == best["verdict"]
        base, alt = first["rows"][0], first["rows"][1]
        assert float(rows[0]["gap"]) == pytest.approx(base["mean_return"] - alt["mean_return"])
        md = (sweep / "pairs.md").read_text()
        assert md.startswith(
            f"4 cells: Multi-CALF **pays** against the better component in {[r['verdict'] for r in rows].count('pays')}"
        )
        assert sorted(p.name for p in sweep.glob("*.png")) == [
            "pairs_heatmap_swap=False.png",
            "pairs_heatmap_swap=True.png",
            "pairs_scatter.png",
        ]
