"""The aggregation of a multirun folder: jobs, settings, replicates, unfinished jobs and the written files."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from torchrl_multicalf.evaluation.aggregation import (
    PARAMS,
    Sweep,
    aggregate,
    collect,
    expected_jobs,
    is_replicate_key,
    job_dirs,
    parse_overrides,
    problem_report,
    public,
    read_job,
    resolved,
    summarize_group,
    unstarted_config,
    write_csv,
)

ROOT = Path(__file__).resolve().parents[2]
BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"
T_975_DF2 = 0.95 / math.sqrt(2 * 0.975 * 0.025)  # Student t quantile, closed form for 2 degrees of freedom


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


def test_replicate_keys_and_overrides():
    assert [is_replicate_key(k) for k in ("multicalf.seed", "seed", "env.seed", "multicalf.seeds")] == [
        True,
        True,
        True,
        False,
    ]
    assert is_replicate_key("agents.base", ["agents.base"]) and not is_replicate_key("agents.alt", ["agents.base"])
    assert parse_overrides(["multicalf.decay=0.9", "++env.name=mock", "+sweep=pairs", "~agents.swap"]) == {
        "multicalf.decay": "0.9",
        "env.name": "mock",
        "sweep": "pairs",
    }


def test_resolved_values():
    config = OmegaConf.create({"multicalf": {"nu": 0.01, "relax": {"p": 0.8}, "seed": None}})
    assert resolved(config, "multicalf.nu", "x") == 0.01
    assert resolved(config, "multicalf.relax", None) == '{"p": 0.8}'
    assert resolved(config, "multicalf.seed", "3") == "3"  # null in the config: the override's value
    assert resolved(None, "multicalf.nu", "0.1") == "0.1"


def test_expected_jobs_of_the_basic_sweeper(tmp_path):
    assert expected_jobs(tmp_path) == (None, "no multirun.yaml")
    fake_multirun_yaml(tmp_path, ["multicalf.decay=0.5,0.9", "multicalf.p_relax=0.5,0.8", "env.name=mock"])
    jobs, reason = expected_jobs(tmp_path)
    assert reason == ""
    assert jobs == [
        ["multicalf.decay=0.5", "multicalf.p_relax=0.5", "env.name=mock"],
        ["multicalf.decay=0.5", "multicalf.p_relax=0.8", "env.name=mock"],
        ["multicalf.decay=0.9", "multicalf.p_relax=0.5", "env.name=mock"],
        ["multicalf.decay=0.9", "multicalf.p_relax=0.8", "env.name=mock"],
    ]
    config = unstarted_config(tmp_path, jobs[3])
    assert (config.multicalf.decay, config.multicalf.p_relax, config.env.name) == (0.9, 0.8, "mock")
    assert "hydra" not in config
    OmegaConf.save({"hydra": {"sweeper": {"_target_": "my.Sweeper"}}}, tmp_path / "multirun.yaml")
    assert expected_jobs(tmp_path) == (None, "the sweeper my.Sweeper does not enumerate its jobs in multirun.yaml")
    OmegaConf.save({"x": 1}, tmp_path / "multirun.yaml")
    assert expected_jobs(tmp_path) == (None, "multirun.yaml has no hydra section")


def test_read_job_fields(tmp_path):
    fake_job(tmp_path, 3, ["multicalf.decay=0.9"], mean_return=5.0)
    data = json.loads((tmp_path / "3" / "results.json").read_text())
    data["rows"] = [
        {"policy": "TD3", "mean_return": 7.0, "fall_rate": 0.5},
        {"policy": "PPO", "mean_return": 6.0, "fall_rate": 0.0},
        *data["rows"],
    ]
    data["pair"] = {"base_policy": "TD3", "alt_policy": "PPO"}
    data["comparison"] = {"against": "TD3", "mean_difference": -2.0, "ci_low": -3.0, "ci_high": -1.0}
    data["comparison"].update(p_value=0.01, verdict="costs")
    (tmp_path / "3" / "results.json").write_text(json.dumps(data))
    row = public(read_job(tmp_path / "3"))
    assert row == {
        "job": "3",
        "num": 3,
        "overrides": "multicalf.decay=0.9",
        "status": "ok",
        "mean_return": 5.0,
        "std_return": 1.0,
        "ci_low": 4.0,
        "ci_high": 6.0,
        "episodes": 3,
        "base_count_mean": 2.0,
        "relax_total": pytest.approx(8.0),
        "error": "",
        "base_mean_return": 7.0,
        "base_fall_rate": 0.5,
        "alt_mean_return": 6.0,
        "alt_fall_rate": 0.0,
        "better": "TD3",
        "gain": -2.0,
        "gain_ci_low": -3.0,
        "gain_ci_high": -1.0,
        "gain_p": 0.01,
        "verdict": "costs",
    }


def test_job_dirs_order(tmp_path):
    for name in ("10", "2", "b", "a"):
        (tmp_path / name / ".hydra").mkdir(parents=True)
    (tmp_path / "3").mkdir()  # no .hydra: not a job
    assert [p.name for p in job_dirs(tmp_path)] == ["2", "10", "a", "b"]


def test_summarize_group_of_one_job_uses_its_episodes():
    job = {"status": "ok", "decay": 0.9, "mean_return": 5.0, "ci_low": 4.0, "ci_high": 6.5, "episodes": 3}
    job.update(base_count_mean=2.0, relax_total=8.0)
    row = summarize_group([job], ["decay"], [])
    assert row == {
        "decay": 0.9,
        "jobs": 1,
        "n": 1,
        "replicates": "",
        "mean_return": 5.0,
        "ci_low": 4.0,
        "ci_high": 6.5,
        "ci_over": "3 episodes",
        "base_count_mean": 2.0,
        "relax_total": 8.0,
        "status": "ok",
    }
    failed = summarize_group([{"status": "failed", "decay": 0.9}], ["decay"], [])
    assert (failed["n"], failed["mean_return"], failed["ci_low"], failed["ci_over"], failed["status"]) == (
        0,
        None,
        None,
        "",
        "1 of 1 jobs failed or left no result",
    )


def test_write_csv(tmp_path):
    write_csv([{"job": "0", "b": 1, "a": 2.5}, {"job": "1", "c": None}], ["job"], tmp_path / "x.csv")
    assert (tmp_path / "x.csv").read_text().splitlines() == ["job,a,b,c", "0,2.5,1,", "1,,,"]


def test_problem_report():
    jobs = [
        {"job": "0", "num": 0, "overrides": "a=1", "status": "ok", "error": ""},
        {"job": "1", "num": 1, "overrides": "a=2", "status": "failed", "error": "ValueError: bad"},
    ]
    assert problem_report(Sweep(jobs=jobs[:1], groups=[], columns=[], replicate_keys=[])) == ""
    sweep = Sweep(jobs=jobs, groups=[], columns=[], replicate_keys=[], unlisted="no multirun.yaml")
    assert problem_report(sweep).splitlines() == [
        "error: 1 of 2 jobs failed or left no result:",
        "  job 1 (a=2): failed: ValueError: bad",
        "  jobs that never started cannot be listed: no multirun.yaml",
    ]


def test_seeds_are_replicates(tmp_path):
    # 2 lambdas x 3 seeds: one row per lambda, its mean over the seeds and a t interval across them
    returns = {0.9: [10.0, 20.0, 30.0], 0.99: [1.0, 2.0, 6.0]}
    num = 0
    for decay, values in returns.items():
        for seed, value in enumerate(values):
            fake_job(tmp_path, num, [f"multicalf.decay={decay}", f"multicalf.seed={seed}"], mean_return=value)
            num += 1
    result = aggregate(tmp_path)
    assert result.replicate_keys == ["multicalf.seed"]
    assert result.columns == list(PARAMS)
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


def test_other_swept_keys_are_not_merged(tmp_path):
    # the old script kept only the last of the jobs that differed in a key it did not know
    fake_job(tmp_path, 0, ["agents.base_reduce=min"], mean_return=1.0)
    fake_job(tmp_path, 1, ["agents.base_reduce=max"], mean_return=5.0)
    result = aggregate(tmp_path)
    assert [(g["agents.base_reduce"], g["n"], g["mean_return"]) for g in result.groups] == [
        ("min", 1, 1.0),
        ("max", 1, 5.0),
    ]
    assert result.groups[0]["ci_over"] == "3 episodes"  # one job per setting: its bootstrap interval
    assert (result.groups[0]["ci_low"], result.groups[0]["ci_high"]) == (0.0, 2.0)


def test_replicate_keys_argument(tmp_path):
    for num, (ckpt, value) in enumerate([("a.pt", 2.0), ("b.pt", 4.0)]):
        fake_job(tmp_path, num, [f"agents.base={ckpt}"], mean_return=value)
    sweep = aggregate(tmp_path, tmp_path / "out", replicate_keys=["agents.base"])
    assert sweep.replicate_keys == ["agents.base"]
    groups = json.loads((tmp_path / "out" / "sweep.json").read_text())["groups"]
    assert [(g["n"], g["mean_return"]) for g in groups] == [(2, 3.0)]
    assert groups[0]["replicates"] == "agents.base=a.pt; agents.base=b.pt"
    assert not (tmp_path / "sweep.md").exists()  # written to out only


def test_unswept_values_are_the_resolved_ones(tmp_path):
    fake_job(tmp_path, 0, ["multicalf.decay=0.9"], mean_return=1.0)
    fake_job(tmp_path, 1, ["multicalf.decay=0.95"], mean_return=2.0)
    result = aggregate(tmp_path)
    assert [(g["multicalf.nu"], g["multicalf.p_relax"], g["multicalf.improvement"]) for g in result.groups] == [
        (0.01, 0.8, "relative"),
        (0.01, 0.8, "relative"),
    ]
    md = (tmp_path / "sweep.md").read_text()
    assert "| 0.95 | 0.8 | 0.01 | relative | 1/1 | 2.0 | [1.0, 3.0] | 3 episodes |" in md
    assert "default" not in md
    assert sorted(p.name for p in tmp_path.glob("heatmap_*.png")) == ["heatmap_nu=0.01.png"]


def test_fixed_override_is_resolved_and_listed(tmp_path):
    fake_job(tmp_path, 0, ["multicalf.nu=0.1", "multicalf.decay=0.9"], mean_return=1.0)
    fake_job(tmp_path, 1, ["multicalf.nu=0.1", "multicalf.decay=0.95"], mean_return=2.0)
    result = aggregate(tmp_path)
    assert [g["multicalf.nu"] for g in result.groups] == [0.1, 0.1]
    assert result.fixed == {}  # multicalf.nu is one of PARAMS: a column, not a fixed key
    assert (tmp_path / "heatmap_nu=0.1.png").is_file()


def test_failed_and_missing_jobs_are_listed(tmp_path):
    task = ["multicalf.decay=0.5,0.9,0.95,0.99"]
    fake_multirun_yaml(tmp_path, task)
    fake_job(tmp_path, 0, ["multicalf.decay=0.5"], mean_return=1.0)
    fake_job(tmp_path, 1, ["multicalf.decay=0.9"], error="RuntimeError: the env crashed")
    fake_job(tmp_path, 2, ["multicalf.decay=0.95"])  # killed: no results.json, no error.txt
    # job 3 (decay=0.99) never started: no folder
    sweep = aggregate(tmp_path)
    assert problem_report(sweep).splitlines() == [
        "error: 3 of 4 jobs failed or left no result:",
        "  job 1 (multicalf.decay=0.9): failed: RuntimeError: the env crashed",
        "  job 2 (multicalf.decay=0.95): no result: the job left no results.json (crashed, killed or still running)",
        "  job #3 (multicalf.decay=0.99): not started: job of the sweep (multirun.yaml) without a folder",
    ]
    result = collect(tmp_path)
    assert [(j["multicalf.decay"], j["status"]) for j in result.jobs] == [
        (0.5, "ok"),
        (0.9, "failed"),
        (0.95, "no result"),
        (0.99, "not started"),
    ]
    assert "1 of 4 jobs finished; 3 failed or left no result." in (tmp_path / "sweep.md").read_text()


def test_unreadable_results_are_a_failed_job(tmp_path):
    # a truncated results.json (a job killed while writing it) stopped the whole aggregation with a traceback
    fake_job(tmp_path, 0, ["multicalf.decay=0.5"], mean_return=1.0)
    fake_job(tmp_path, 1, ["multicalf.decay=0.9"], mean_return=2.0)
    (tmp_path / "1" / "results.json").write_text('{"rows": [')
    fake_job(tmp_path, 2, ["multicalf.decay=0.95"], mean_return=3.0)
    results = json.loads((tmp_path / "2" / "results.json").read_text())
    results["rows"][0]["policy"] = "TD3"
    (tmp_path / "2" / "results.json").write_text(json.dumps(results))
    sweep = aggregate(tmp_path)
    assert problem_report(sweep).splitlines()[:3] == [
        "error: 2 of 3 jobs failed or left no result:",
        "  job 1 (multicalf.decay=0.9): failed: results.json unreadable "
        "(JSONDecodeError: Expecting value: line 1 column 11 (char 10))",
        "  job 2 (multicalf.decay=0.95): failed: results.json unreadable (no Multi-CALF row)",
    ]
    result = collect(tmp_path)
    assert [(j["multicalf.decay"], j["status"]) for j in result.jobs] == [
        (0.5, "ok"),
        (0.9, "failed"),
        (0.95, "failed"),
    ]


def test_a_sweep_whose_jobs_cannot_be_enumerated_says_so(tmp_path):
    # an interval sweep (or a glob over config groups): the unstarted jobs cannot be named, and the tables say so
    fake_multirun_yaml(tmp_path, ["multicalf.decay=interval(0.5,0.9)"])
    fake_job(tmp_path, 0, ["multicalf.decay=0.5"], error="RuntimeError: the env crashed")
    sweep = aggregate(tmp_path)
    reason = (
        "the sweep's overrides cannot be enumerated here (Can only enumerate CHOICE and RANGE sweeps, "
        "type is ValueType.INTERVAL_SWEEP)"
    )
    assert sweep.unlisted == reason
    assert f"Jobs that never started cannot be listed: {reason}." in (tmp_path / "sweep.md").read_text()
    assert problem_report(sweep).splitlines()[-1] == f"  jobs that never started cannot be listed: {reason}"


def test_no_jobs(tmp_path):
    with pytest.raises(ValueError, match="no Hydra job folders"):
        aggregate(tmp_path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        aggregate(tmp_path / "missing")


def test_second_pass_writes_the_same_files(tmp_path):
    fake_job(tmp_path, 0, ["multicalf.decay=0.9"], mean_return=1.0)
    fake_job(tmp_path, 1, ["multicalf.decay=0.95"], mean_return=2.0)
    aggregate(tmp_path)
    before = {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
    (tmp_path / "heatmap_stale.png").write_bytes(b"")  # a figure of an earlier pass is removed
    aggregate(tmp_path)
    assert before == {p.name: p.read_bytes() for p in tmp_path.iterdir() if p.is_file()}
