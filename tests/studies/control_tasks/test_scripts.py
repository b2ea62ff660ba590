"""studies/control_tasks: train a base's snapshots, evaluate them on the published trials, select and ship stages."""

from __future__ import annotations

import csv
import json

import pytest
from stable_baselines3 import PPO

from studies.control_tasks.tasks import TASKS
from tests.scripts.conftest import run_script
from torchrl_multicalf.agents.checkpoint import sha256_of, verify_sha256


@pytest.mark.slow
def test_train_then_select(tmp_path):
    run = tmp_path / "run"
    run_script("studies.control_tasks.train_base", "pendulum", "--out", str(run), "--total-timesteps", "2048",
               "--snapshot-every", "1024")  # fmt: skip
    assert sorted(p.name for p in (run / "snapshots").iterdir()) == [
        "ppo_1024_steps.zip",
        "ppo_2048_steps.zip",
        "ppo_final_2048_steps.zip",
    ]
    info = json.loads((run / "run.json").read_text())
    assert (info["seed"], info["num_timesteps"], info["ppo_kwargs"]["gamma"]) == (6, 2048, 0.98)
    model = PPO.load(run / "snapshots" / "ppo_2048_steps.zip", device="cpu")
    assert (model.n_steps, model.use_sde, model.sde_sample_freq, model.seed) == (2048, True, 4, 6)

    ship = tmp_path / "ship"
    proc = run_script("studies.control_tasks.select_stages", "pendulum", "--run", str(run), "--ship", str(ship))
    with (run / "snapshot_returns.csv").open() as file:
        rows = {int(r["steps"]): r for r in csv.DictReader(file)}
    assert sorted(rows) == [1024, 2048]
    returns = {s: float(r["mean_return"]) for s, r in rows.items()}
    stages = json.loads((ship / "stages.json").read_text())["stages"]
    for stage, target in TASKS["pendulum"].stage_returns.items():
        nearest = min(returns, key=lambda s: (abs(returns[s] - target), s))
        assert stages[stage]["selected_steps"] == nearest
        assert stages[stage]["selected_return"] == returns[nearest]
        name = f"ppo_{stage.lower()}_{nearest}_steps.zip"
        assert verify_sha256(ship / name) is True
        assert sha256_of(ship / name) == rows[nearest]["sha256"]
        assert stages[stage]["return_at_published_frames"] is None  # 9k/33k/96k: not in a 2048-step run
    assert '"snapshots_evaluated": 2' in proc.stdout

    # a second selection reads the table instead of running the snapshots again
    again = run_script("studies.control_tasks.select_stages", "pendulum", "--run", str(run))
    assert "goal" not in again.stdout.split("{", 1)[0]


def test_a_truncated_cell_is_run_again(tmp_path):
    # a killed run leaves no truncated cell behind (atomic writes), and a truncated or foreign file is not "done"
    from studies.control_tasks import run_cells

    whole = tmp_path / "whole.json"
    whole.write_text(json.dumps({"trials": 2, "returns": [1.0, 2.0]}))
    truncated = tmp_path / "truncated.json"
    truncated.write_text(whole.read_text()[:20])
    short = tmp_path / "short.json"
    short.write_text(json.dumps({"trials": 3, "returns": [1.0]}))
    assert run_cells.cell_is_complete(whole)
    assert not run_cells.cell_is_complete(truncated) and not run_cells.cell_is_complete(short)
    assert not run_cells.cell_is_complete(tmp_path / "missing.json")
