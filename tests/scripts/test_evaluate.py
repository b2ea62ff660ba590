"""scripts/evaluate.py on the mock env and on the shipped checkpoints."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
MOCK = ["env.name=mock", "env.max_episode_steps=25", "env.num_envs=4", "stats.bootstrap_resamples=500"]


def results(run: Path) -> dict:
    return json.loads((run / "results.json").read_text())


def test_mock_table_and_reproducibility(tmp_path, script_runner):
    # run a in the test's process (how the script tests run), run b in a fresh Python (how a user runs it)
    in_test = script_runner("evaluate.py", *MOCK, f"hydra.run.dir={tmp_path}/a")
    fresh = script_runner("evaluate.py", *MOCK, f"hydra.run.dir={tmp_path}/b", fresh_process=True)
    a, b = results(tmp_path / "a"), results(tmp_path / "b")

    # the same console lines, but for their time stamps and run folder
    def lines(proc, run):
        return [line.split("] ", 1)[-1].replace(str(tmp_path / run), "RUN") for line in proc.stdout.splitlines()]

    assert lines(in_test, "a") == lines(fresh, "b") and len(lines(fresh, "b")) >= 5
    assert [r["policy"] for r in a["rows"]] == ["base", "alternative", "Multi-CALF"]
    for row in a["rows"]:
        assert row["ci_low"] <= row["mean_return"] <= row["ci_high"]
        assert row["episodes"] == 4
    assert a == b  # same seeds, same numbers
    md = (tmp_path / "a" / "results.md").read_text()
    assert "95% bootstrap CI" in md and "Paired comparison" in md
    for name in ("returns.png", "base_fraction.png", "base_count.png", "policy_states.png", "results.csv"):
        assert (tmp_path / "a" / name).is_file()
    # the mock base always shows the larger improvement early on: it acts, but finitely often
    assert 0 < a["base_count_mean"] <= a["relax_total"]


def test_coin_seed_changes_multicalf_only(tmp_path, script_runner):
    script_runner("evaluate.py", *MOCK, "multicalf.seed=1", "multicalf.p_relax=0.5", f"hydra.run.dir={tmp_path}/c")
    script_runner("evaluate.py", *MOCK, "multicalf.seed=2", "multicalf.p_relax=0.5", f"hydra.run.dir={tmp_path}/d")
    c, d = results(tmp_path / "c"), results(tmp_path / "d")
    assert c["rows"][:2] == d["rows"][:2]
    assert c["base_count_per_episode"] != d["base_count_per_episode"]


@pytest.mark.mujoco
@pytest.mark.skipif(not (ROOT / "checkpoints/hopper-v5/SHA256SUMS").is_file(), reason="no shipped checkpoints yet")
def test_shipped_checkpoints(tmp_path, script_runner):
    script_runner(
        "evaluate.py",
        "env.num_envs=2",
        "env.max_episode_steps=50",
        "stats.bootstrap_resamples=200",
        f"hydra.run.dir={tmp_path}",
    )
    r = results(tmp_path)
    assert [row["policy"] for row in r["rows"]] == ["TD3", "PPO", "Multi-CALF"]
    assert all(row["episodes"] == 2 for row in r["rows"])


@pytest.mark.mujoco
def test_checkpoint_paths_resolve_from_any_working_directory(tmp_path):
    """The defaults (``shipped:...``) work from any folder; a relative ``agents.base`` starts at the launch folder,
    as ``checkpoint.resume`` does."""
    import os
    import shutil
    import subprocess
    import sys

    from .conftest import ROOT

    shutil.copy(ROOT / "checkpoints" / "hopper-v5" / "td3.pt", tmp_path / "mytd3.pt")
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts" / "evaluate.py"),
            "env.num_envs=2",
            "env.max_episode_steps=5",
            "output.figures=false",
            "agents.base=mytd3.pt",
            f"hydra.run.dir={tmp_path / 'out'}",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "RL_WARNINGS": "0"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert (tmp_path / "out" / "results.json").is_file()


def test_budget_sets_the_schedule(tmp_path, script_runner):
    script_runner("evaluate.py", *MOCK, "multicalf.budget=5", "multicalf.p_relax=0.5", f"hydra.run.dir={tmp_path}/e")
    assert results(tmp_path / "e")["relax_total"] == pytest.approx(5.0)


def test_recommendation_against_each_component(tmp_path, script_runner):
    script_runner("evaluate.py", *MOCK, f"hydra.run.dir={tmp_path}")
    r = results(tmp_path)
    means = {row["policy"]: row["mean_return"] for row in r["rows"]}
    # one paired comparison per component, the better one first; its verdict follows its CI
    assert [c["against"] for c in r["comparisons"]] == sorted(["base", "alternative"], key=lambda k: -means[k])
    assert r["comparison"] == r["comparisons"][0]
    mc = r["rows"][-1]["returns"]
    for c in r["comparisons"]:
        other = next(row["returns"] for row in r["rows"] if row["policy"] == c["against"])
        assert c["mean_difference"] == pytest.approx(sum(m - o for m, o in zip(mc, other, strict=True)) / len(mc))
        assert c["ci_low"] <= c["mean_difference"] <= c["ci_high"]
        # 4 episodes (MOCK): fewer than the 6 an exact sign-flip test needs for p < 0.05, whatever the CI says
        assert (c["pairs"], c["min_pairs"], c["verdict"]) == (4, 6, "too few episodes")
    md = (tmp_path / "results.md").read_text()
    best = r["comparison"]
    assert (
        f"Recommendation: against the better component ({best['against']}), **too few episodes for a verdict** "
        f"(n = 4; at least 6 needed for p < 0.05): {best['mean_difference']:+.1f} per episode, 95% CI "
        f"[{best['ci_low']:+.1f}, {best['ci_high']:+.1f}], sign-flip p = {best['p_value']:.4f}; about "
        f"{best['episodes_to_resolve']} episodes would resolve the observed spread "
        f"(env.num_envs={best['episodes_to_resolve']})." in md
    )
    assert md.count("Paired comparison") == 2
    assert [row["fall_rate"] for row in r["rows"]] == [1.0, 1.0, 1.0]  # MockEnv episodes end by termination


@pytest.mark.mujoco
def test_swap_and_single_policy_cache(tmp_path, script_runner):
    small = ["env.num_envs=2", "env.max_episode_steps=30", "stats.bootstrap_resamples=200", "output.figures=false"]
    cache = f"cache.dir={tmp_path}/cache"
    script_runner("evaluate.py", *small, cache, f"hydra.run.dir={tmp_path}/a")
    script_runner("evaluate.py", *small, cache, "agents.swap=true", f"hydra.run.dir={tmp_path}/b")
    a, b = results(tmp_path / "a"), results(tmp_path / "b")
    assert [row["policy"] for row in a["rows"]] == ["TD3", "PPO", "Multi-CALF"]
    assert [row["policy"] for row in b["rows"]] == ["PPO", "TD3", "Multi-CALF"]
    assert (b["pair"]["base_policy"], Path(b["pair"]["base"]).name) == ("PPO", "ppo.pt")
    # the shipped checkpoints are named relative to the repository, not by this machine's absolute path
    assert (a["pair"]["base"], a["pair"]["alt"]) == ("checkpoints/hopper-v5/td3.pt", "checkpoints/hopper-v5/ppo.pt")
    # each single policy ran once and was read back from the cache in the second job
    assert len(list((tmp_path / "cache").glob("*.json"))) == 2
    assert "read from" in (tmp_path / "b" / "evaluate.log").read_text()
    assert a["rows"][0] == b["rows"][1] and a["rows"][1] == b["rows"][0]
    assert a["rows"][2] != b["rows"][2]  # the roles matter for the combination


def test_says_what_it_runs_and_shows_progress(tmp_path, script_runner):
    proc = script_runner("evaluate.py", *MOCK, "output.figures=false", f"hydra.run.dir={tmp_path}")
    start = (
        "evaluating base, alternative, Multi-CALF on 4 episodes each of at most 25 steps (mock, env.seed=0; fewer "
        f"with env.num_envs=N); results go to {tmp_path}"
    )
    assert f"[__main__][INFO] - {start}" in proc.stdout
    assert start in (tmp_path / "evaluate.log").read_text()
    # one tqdm bar per policy over its steps, each run to the end
    for name in ("base", "alternative", "Multi-CALF"):
        assert f"{name} (4 episodes): 100%|" in proc.stderr and proc.stderr.count(f"{name} (4 episodes):") >= 2
    assert proc.stderr.count("| 25/25 [") >= 3
    quiet = script_runner(
        "evaluate.py", *MOCK, "output.figures=false", "output.progress_bar=false", f"hydra.run.dir={tmp_path}/q"
    )
    assert "episodes):" not in quiet.stderr


def test_own_pair_sb3_zip_and_a_controller(tmp_path, script_runner):
    # a user's own pair: an SB3 model zip as the base, a controller as the alternative with its value fitted on the
    # spot (agents.alt_value unset), the goal box and the goal lock; no rollout written by the user
    proc = script_runner(
        "evaluate.py",
        "env.name=Pendulum-v1",
        "env.max_episode_steps=200",
        "env.num_envs=6",
        "agents.base=shipped:control_tasks/pendulum/ppo_high_60000_steps.zip",
        "agents.alt=controller:energy_swing_up",
        "agents.value_rounds=1",
        "env.goal_box=[[1.0,0.0,0.0],[0.05,0.05,0.3]]",
        "multicalf.goal_lock=true",
        "multicalf.nu=0.015502",
        "output.figures=false",
        f"hydra.run.dir={tmp_path}",
    )
    r = results(tmp_path)
    assert [row["policy"] for row in r["rows"]] == ["SB3 PPO", "EnergySwingUpController", "Multi-CALF"]
    assert all("goal_rate" in row for row in r["rows"]) and r["rows"][1]["goal_rate"] == 1.0
    assert 0.0 < r["alt_share"] < 1.0 and r["comparison"]["margin"] > 0
    md = (tmp_path / "results.md").read_text()
    assert "| goal reached |" in md and "the alternative acted at" in md
    assert "fitting EnergySwingUpController's value on its own returns (gamma 0.99" in proc.stdout + proc.stderr


def test_a_file_that_is_not_a_component(tmp_path):
    from .conftest import script_error

    err = script_error("evaluate.py", "agents.base=README.md", f"hydra.run.dir={tmp_path}")
    assert (
        "README.md is not a checkpoint of this package (a TD3/PPO .pt), an SB3 model (.zip) or 'controller:NAME'" in err
    )
    assert "weights_only=False" not in err
    err = script_error("evaluate.py", "agents.alt=controller:pid", f"hydra.run.dir={tmp_path}")
    assert "no controller named 'pid'" in err


def test_unknown_env_names_the_env(tmp_path):
    from .conftest import script_error

    err = script_error("evaluate.py", "env.name=Hoper-v5", f"hydra.run.dir={tmp_path}")
    assert "env.name='Hoper-v5' is not a registered Gymnasium env; did you mean 'Hopper-v5'" in err
    assert "checkpoint" not in err.split("env.name=")[-1]


@pytest.mark.mujoco
def test_ctrl_c_exits_with_one_line_and_marks_the_folder(tmp_path):
    import os
    import signal
    import subprocess
    import sys
    import time

    from .conftest import ROOT

    proc = subprocess.Popen(
        [
            sys.executable,
            str(ROOT / "scripts" / "evaluate.py"),
            "output.progress_bar=false",
            f"hydra.run.dir={tmp_path}",
        ],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "RL_WARNINGS": "0"},
        # as from a terminal: Ctrl-C's default disposition, whatever the test process inherited (a process started with
        # SIGINT ignored keeps it ignored, and Python then installs no KeyboardInterrupt handler)
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    deadline = time.time() + 120
    while not (tmp_path / "evaluate.log").is_file() or "evaluating" not in (tmp_path / "evaluate.log").read_text():
        assert proc.poll() is None and time.time() < deadline
        time.sleep(0.2)
    time.sleep(1.0)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err[-2000:]
    assert "Traceback" not in out + err
    assert "evaluation interrupted (Ctrl-C)" in out + err
    assert (tmp_path / "interrupted.txt").is_file() and not (tmp_path / "results.json").exists()


def test_render_only_rewrites_the_tables_from_results_json(tmp_path, script_runner):
    # the paper-like pair whose comparison against its other component was "costs" on the CI alone (p = 0.053)
    shipped = ROOT / "docs" / "results" / "paper_like" / "td3_s2_00375000__ppo_s2_00800768"
    saved = json.loads((shipped / "results.json").read_text())
    for c in saved["comparisons"]:
        for key in ("unfinished_pairs", "margin", "min_pairs", "episodes_to_resolve"):
            c.pop(key)  # as written before the minimum meaningful difference
    saved["comparisons"][1]["verdict"] = "costs"
    saved["comparison"] = saved["comparisons"][0]
    (tmp_path / "results.json").write_text(json.dumps(saved, indent=2))
    proc = script_runner("evaluate.py", "--render-only", str(tmp_path))
    assert proc.stdout == f"{tmp_path}: TD3: costs -> inconclusive\n"
    for name in ("results.md", "results.json", "results.csv"):
        assert (tmp_path / name).read_text() == (shipped / name).read_text()
