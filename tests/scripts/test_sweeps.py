"""Hydra multirun sweeps (joblib and submitit_local launchers) and scripts/aggregate.py."""

from __future__ import annotations

import csv
import importlib.util
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[2]
TINY = [
    "env.name=mock",
    "env.max_episode_steps=20",
    "env.num_envs=3",
    "stats.bootstrap_resamples=100",
    "output.figures=false",
]
BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"
T_975_DF2 = 0.95 / math.sqrt(2 * 0.975 * 0.025)  # Student t quantile, closed form for 2 degrees of freedom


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
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "aggregate.py"), *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )


def load_aggregate():
    spec = importlib.util.spec_from_file_location("aggregate", ROOT / "scripts" / "aggregate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # its dataclass resolves annotations through sys.modules
    spec.loader.exec_module(module)
    return module


def composed(overrides: list[str]):
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        return compose(config_name="evaluate", overrides=overrides)


def fake_job(sweep: Path, num: int, overrides: list[str], *, mean_return: float | None = None, error: str = ""):
    """A job folder as Hydra and scripts/evaluate.py leave it: .hydra/{config,hydra,overrides}.yaml and results."""
    job = sweep / str(num)
    (job / ".hydra").mkdir(parents=True)
    cfg = composed(overrides)
    OmegaConf.save(cfg, job / ".hydra" / "config.yaml")
    (job / ".hydra" / "overrides.yaml").write_text(yaml.safe_dump(overrides))
    (job / ".hydra" / "hydra.yaml").write_text(yaml.safe_dump({"hydra": {"job": {"name": "evaluate", "num": num}}}))
    (job / "evaluate.log").write_text("")
    if error:
        (job / "error.txt").write_text(error + "\n")
    if mean_return is not None:
        row = {
            "policy": "Multi-CALF",
            "episodes": 3,
            "mean_return": mean_return,
            "std_return": 1.0,
            "ci_low": mean_return - 1.0,
            "ci_high": mean_return + 1.0,
            "mean_length": 19.0,
            "returns": [mean_return - 1.0, mean_return, mean_return + 1.0],
        }
        relax_total = cfg.multicalf.p_relax / (1 - cfg.multicalf.decay)
        results = {"rows": [row], "comparison": None, "level": 0.95, "base_count_mean": 2.0, "base_count_max": 3}
        results.update(base_count_per_episode=[1, 2, 3], last_base_step=[4, 5, 6], relax_total=relax_total)
        (job / "results.json").write_text(json.dumps(results, indent=2))
    return job


def fake_multirun_yaml(sweep: Path, task: list[str]) -> None:
    """``multirun.yaml`` as the basic sweeper saves it: the config, the sweeper and the sweep's overrides."""
    cfg = OmegaConf.to_container(composed([o for o in task if "," not in o]))
    cfg["hydra"] = {"sweeper": {"_target_": BASIC_SWEEPER, "params": None}, "overrides": {"task": task}}
    (sweep / "multirun.yaml").write_text(yaml.safe_dump(cfg))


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
    aggregate = load_aggregate()
    result = aggregate.aggregate(sweep)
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
    aggregate.aggregate(sweep)
    assert before == {p.name: p.read_bytes() for p in sweep.glob("*.*") if p.suffix in (".md", ".csv", ".json")}
    # the command line exits with status 1 and names the failed jobs
    cli = run_aggregate(str(sweep))
    assert cli.returncode == 1
    assert "error: 2 of 4 jobs failed or left no result:" in cli.stderr
    assert "job 2 (" in cli.stderr and "job 3 (" in cli.stderr and "job 0 (" not in cli.stderr
    # a job whose results vanished is reported as having no result, not dropped
    (sweep / "0" / "results.json").unlink()
    result = aggregate.aggregate(sweep)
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
    result = load_aggregate().aggregate(sweep)
    assert [j["status"] for j in result.jobs] == ["ok", "ok"]
    assert [j["multicalf.decay"] for j in result.jobs] == [0.5, 0.9]
    assert run_aggregate(str(sweep)).returncode == 0


class TestAggregate:
    def test_seeds_are_replicates(self, tmp_path):
        # 2 lambdas x 3 seeds: one row per lambda, its mean over the seeds and a t interval across them
        returns = {0.9: [10.0, 20.0, 30.0], 0.99: [1.0, 2.0, 6.0]}
        num = 0
        for decay, values in returns.items():
            for seed, value in enumerate(values):
                fake_job(tmp_path, num, [f"multicalf.decay={decay}", f"multicalf.seed={seed}"], mean_return=value)
                num += 1
        result = load_aggregate().aggregate(tmp_path)
        assert result.replicate_keys == ["multicalf.seed"]
        assert [(g["multicalf.decay"], g["n"], g["mean_return"]) for g in result.groups] == [
            (0.9, 3, 20.0),
            (0.99, 3, 3.0),
        ]
        g = result.groups[0]  # s = 10
        assert (g["ci_low"], g["ci_high"]) == (
            pytest.approx(20 - T_975_DF2 * 10 / math.sqrt(3), rel=1e-12),
            pytest.approx(20 + T_975_DF2 * 10 / math.sqrt(3), rel=1e-12),
        )
        assert g["ci_over"] == "3 replicates"
        assert g["replicates"] == "multicalf.seed=0; multicalf.seed=1; multicalf.seed=2"
        assert "multicalf.seed" not in result.columns
        md = (tmp_path / "sweep.md").read_text()
        assert "Replicates: multicalf.seed (mean and 95% t interval across them)." in md
        assert "| 0.99 | 0.8 | 0.01 | relative | 3/3 | 3.0 |" in md
        groups = json.loads((tmp_path / "sweep.json").read_text())["groups"]
        assert [g["mean_return"] for g in groups] == [20.0, 3.0]
        assert (tmp_path / "sweep.csv").read_text().count("\n") == 3  # header + 2 settings
        assert (tmp_path / "jobs.csv").read_text().count("\n") == 7  # header + 6 jobs

    def test_other_swept_keys_are_not_merged(self, tmp_path):
        # the old script kept only the last of the jobs that differed in a key it did not know
        fake_job(tmp_path, 0, ["agents.base_reduce=min"], mean_return=1.0)
        fake_job(tmp_path, 1, ["agents.base_reduce=max"], mean_return=5.0)
        result = load_aggregate().aggregate(tmp_path)
        assert [(g["agents.base_reduce"], g["n"], g["mean_return"]) for g in result.groups] == [
            ("min", 1, 1.0),
            ("max", 1, 5.0),
        ]
        assert result.groups[0]["ci_over"] == "3 episodes"  # one job per setting: its bootstrap interval
        assert (result.groups[0]["ci_low"], result.groups[0]["ci_high"]) == (0.0, 2.0)

    def test_replicate_keys_option(self, tmp_path):
        for num, (ckpt, value) in enumerate([("a.pt", 2.0), ("b.pt", 4.0)]):
            fake_job(tmp_path, num, [f"agents.base={ckpt}"], mean_return=value)
        (tmp_path / "out").mkdir()
        assert (
            load_aggregate().main([str(tmp_path), "--replicate-keys", "agents.base", "--out", str(tmp_path / "out")])
            == 0
        )
        groups = json.loads((tmp_path / "out" / "sweep.json").read_text())["groups"]
        assert [(g["n"], g["mean_return"]) for g in groups] == [(2, 3.0)]
        assert groups[0]["replicates"] == "agents.base=a.pt; agents.base=b.pt"

    def test_unswept_values_are_the_resolved_ones(self, tmp_path):
        fake_job(tmp_path, 0, ["multicalf.decay=0.9"], mean_return=1.0)
        fake_job(tmp_path, 1, ["multicalf.decay=0.95"], mean_return=2.0)
        result = load_aggregate().aggregate(tmp_path)
        assert [(g["multicalf.nu"], g["multicalf.p_relax"], g["multicalf.improvement"]) for g in result.groups] == [
            (0.01, 0.8, "relative"),
            (0.01, 0.8, "relative"),
        ]
        md = (tmp_path / "sweep.md").read_text()
        assert "| 0.95 | 0.8 | 0.01 | relative | 1/1 | 2.0 | [1.0, 3.0] | 3 episodes |" in md
        assert "default" not in md
        assert sorted(p.name for p in tmp_path.glob("heatmap_*.png")) == ["heatmap_nu=0.01.png"]

    def test_fixed_override_is_resolved_and_listed(self, tmp_path):
        fake_job(tmp_path, 0, ["multicalf.nu=0.1", "multicalf.decay=0.9"], mean_return=1.0)
        fake_job(tmp_path, 1, ["multicalf.nu=0.1", "multicalf.decay=0.95"], mean_return=2.0)
        result = load_aggregate().aggregate(tmp_path)
        assert [g["multicalf.nu"] for g in result.groups] == [0.1, 0.1]
        assert (tmp_path / "heatmap_nu=0.1.png").is_file()

    def test_failed_and_missing_jobs_exit_non_zero(self, tmp_path, capsys):
        task = ["multicalf.decay=0.5,0.9,0.95,0.99"]
        fake_multirun_yaml(tmp_path, task)
        fake_job(tmp_path, 0, ["multicalf.decay=0.5"], mean_return=1.0)
        fake_job(tmp_path, 1, ["multicalf.decay=0.9"], error="RuntimeError: the env crashed")
        fake_job(tmp_path, 2, ["multicalf.decay=0.95"])  # killed: no results.json, no error.txt
        # job 3 (decay=0.99) never started: no folder
        aggregate = load_aggregate()
        assert aggregate.main([str(tmp_path)]) == 1
        err = capsys.readouterr().err
        assert err.splitlines() == [
            "error: 3 of 4 jobs failed or left no result:",
            "  job 1 (multicalf.decay=0.9): failed: RuntimeError: the env crashed",
            "  job 2 (multicalf.decay=0.95): no result: "
            "the job left no results.json (crashed, killed or still running)",
            "  job #3 (multicalf.decay=0.99): not started: job of the sweep (multirun.yaml) without a folder",
        ]
        result = aggregate.collect(tmp_path)
        assert [(j["multicalf.decay"], j["status"]) for j in result.jobs] == [
            (0.5, "ok"),
            (0.9, "failed"),
            (0.95, "no result"),
            (0.99, "not started"),
        ]
        assert "1 of 4 jobs finished; 3 failed or left no result." in (tmp_path / "sweep.md").read_text()

    def test_cli_exit_status(self, tmp_path):
        fake_job(tmp_path, 0, ["multicalf.decay=0.5"], mean_return=1.0)
        fake_job(tmp_path, 1, ["multicalf.decay=0.9"], error="ValueError: bad")
        proc = run_aggregate(str(tmp_path))
        assert proc.returncode == 1
        assert "job 1 (multicalf.decay=0.9): failed: ValueError: bad" in proc.stderr
        assert "1 of 2 jobs finished; 1 failed or left no result." in proc.stdout

    def test_unreadable_results_are_a_failed_job(self, tmp_path, capsys):
        # a truncated results.json (a job killed while writing it) stopped the whole aggregation with a traceback
        fake_job(tmp_path, 0, ["multicalf.decay=0.5"], mean_return=1.0)
        fake_job(tmp_path, 1, ["multicalf.decay=0.9"], mean_return=2.0)
        (tmp_path / "1" / "results.json").write_text('{"rows": [')
        fake_job(tmp_path, 2, ["multicalf.decay=0.95"], mean_return=3.0)
        results = json.loads((tmp_path / "2" / "results.json").read_text())
        results["rows"][0]["policy"] = "TD3"
        (tmp_path / "2" / "results.json").write_text(json.dumps(results))
        aggregate = load_aggregate()
        assert aggregate.main([str(tmp_path)]) == 1
        err = capsys.readouterr().err.splitlines()
        assert err[:3] == [
            "error: 2 of 3 jobs failed or left no result:",
            "  job 1 (multicalf.decay=0.9): failed: results.json unreadable "
            "(JSONDecodeError: Expecting value: line 1 column 11 (char 10))",
            "  job 2 (multicalf.decay=0.95): failed: results.json unreadable (no Multi-CALF row)",
        ]
        result = aggregate.collect(tmp_path)
        assert [(j["multicalf.decay"], j["status"]) for j in result.jobs] == [
            (0.5, "ok"),
            (0.9, "failed"),
            (0.95, "failed"),
        ]

    def test_a_sweep_whose_jobs_cannot_be_enumerated_says_so(self, tmp_path, capsys):
        # an interval sweep (or a glob over config groups): the unstarted jobs cannot be named, and the tables say so
        fake_multirun_yaml(tmp_path, ["multicalf.decay=interval(0.5,0.9)"])
        fake_job(tmp_path, 0, ["multicalf.decay=0.5"], error="RuntimeError: the env crashed")
        assert load_aggregate().main([str(tmp_path)]) == 1
        reason = (
            "the sweep's overrides cannot be enumerated here (Can only enumerate CHOICE and RANGE sweeps, "
            "type is ValueType.INTERVAL_SWEEP)"
        )
        assert f"Jobs that never started cannot be listed: {reason}." in (tmp_path / "sweep.md").read_text()
        assert capsys.readouterr().err.splitlines()[-1] == f"  jobs that never started cannot be listed: {reason}"

    def test_no_jobs(self, tmp_path):
        with pytest.raises(ValueError, match="no Hydra job folders"):
            load_aggregate().aggregate(tmp_path)


class TestPairMap:
    """A sweep over pairs (agents.base x agents.alt x agents.swap) gets the map instead of lambda x p_relax heatmaps."""

    def test_mock_sweep_over_pairs(self, tmp_path):
        sweep = tmp_path / "pairs"
        proc = multirun(
            "agents.base=a.pt,b.pt", "agents.alt=c.pt", "agents.swap=false,true", f"hydra.sweep.dir={sweep}"
        )
        assert proc.returncode == 0, proc.stderr[-3000:]
        result = load_aggregate().aggregate(sweep)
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
