"""The guarded-training study's summary: reading the runs' logs into rows, and the table."""

from __future__ import annotations

from omegaconf import OmegaConf

from studies.guarded_training.arms import run_rows, run_scalars, summary_markdown


def write(run, name, rows):
    path = run / "td3_Pendulum-v1" / "scalars" / name
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{f},{v}\n" for f, v in rows))


def test_rows_of_the_finished_runs(tmp_path):
    cfg = OmegaConf.create({"env": {"name": "Pendulum-v1"}})
    run = tmp_path / "guarded_s1"
    write(run, "eval/reward.csv", [(2000, -900.0), (4000, -300.0), (6000, -400.0)])
    write(run, "train/goal_at_end.csv", [(1000, 0.0), (2000, 1.0), (3000, 1.0), (4000, 1.0)])
    write(run, "train/worst_distance.csv", [(1000, 2.0), (4000, 1.0)])
    write(run, "train/worst_distance_max.csv", [(1000, 3.0), (4000, 1.5)])
    write(run, "train/base_actions.csv", [(1000, 10.0), (4000, 30.0)])
    write(run, "train/base_actions_max.csv", [(1000, 12.0), (4000, 41.0)])
    (tmp_path / "plain_s0").mkdir()  # not finished: no evaluation yet
    rows, curves, worst = run_rows(cfg, tmp_path, early=2000)
    assert rows == [
        {
            "arm": "guarded",
            "seed": 1,
            "eval_final": -400.0,
            "eval_best": -300.0,
            "goal_rate": 0.75,
            "goal_rate_early": 0.5,
            "worst_distance_mean": 1.5,
            "worst_distance_max": 3.0,
            "base_actions_mean": 20.0,
            "base_actions_max": 41.0,
            "episodes": 4,
        }
    ]
    assert curves[("guarded", 1)][-1] == (6000, -400.0) and worst[("guarded", 1)] == [(1000, 2.0), (4000, 1.0)]
    assert run_scalars(tmp_path / "plain_s0", "Pendulum-v1", "eval/reward.csv") == []


def test_table_means_per_arm_and_the_alternative_with_its_certificate():
    base = {"eval_best": 0.0, "goal_rate": 1.0, "goal_rate_early": 1.0, "worst_distance_mean": 0.1, "episodes": 3}
    rows = [
        {**base, "arm": "plain", "seed": 0, "eval_final": -10.0, "worst_distance_max": 0.2, "base_actions_mean": None},
        {**base, "arm": "plain", "seed": 1, "eval_final": -20.0, "worst_distance_max": 0.4, "base_actions_mean": None},
    ]
    alone = {
        "eval_mean": -5.0,
        "eval_std": 1.0,
        "goal_rate": 1.0,
        "worst_distance_mean": 0.1,
        "worst_distance_max": 0.2,
        "episodes": 300,
        "certified_worst_mean": 0.3,
        "certified_worst_max": 0.5,
    }
    md = summary_markdown(rows, alone, early=100, budget=80.0, name="LQR controller").splitlines()
    assert md[2] == "| plain, seed 0 | -10.0 | 0.0 | 100.0% | 100.0% | 0.1 (0.2) | - | 3 |"
    assert md[4] == "| **plain, mean of 2** | -15.0 | 0.0 | 100.0% | 100.0% | 0.1 (0.4) | | |"
    assert md[-1].startswith("LQR controller alone: evaluation return -5.0 +/- 1.0")
    assert md[-1].endswith(
        "its certificate bounds the worst distance by 0.3 on average (0.5 at most) on the same episodes."
    )
