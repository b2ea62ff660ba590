"""train_ppo.py constraint.enabled=true: PPO-Lagrangian end to end, its logs, its checkpoint, its resume."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_multicalf.agents import load_ppo

from .conftest import script_error, train_and_resume
from .test_train_scripts import scalars

TINY = [
    "--config-name",
    "ppo_lagrangian_pendulum",
    "collector.frames_per_batch=200",
    "loss.mini_batch_size=100",
    "loss.ppo_epochs=1",
    "logger.eval_interval=200",
    "logger.eval_episodes=1",
    "network.hidden_sizes=[8]",
    "logger.progress_bar=false",
    "checkpoint.interval=200",
    "checkpoint.snapshot_interval=200",
    "checkpoint.path=ppo.pt",  # train_and_resume resumes <run>/ppo.pt
]
EXP = "ppo_lagrangian_Pendulum-v1"


def test_trains_logs_the_multiplier_and_resumes_it(tmp_path):
    root = train_and_resume("train_ppo.py", *TINY, root=tmp_path, frames=400, then=600)
    # every 200-frame batch ends one 200-step episode, outside the goal: lambda climbs 0.095 a batch, and the resumed
    # run carries it on from its checkpoint
    a = scalars(root / "a", EXP, "train/lagrange_multiplier")
    b = scalars(root / "b", EXP, "train/lagrange_multiplier")
    assert [f for f, _ in a] == [200, 400] and [v for _, v in a] == pytest.approx([0.095, 0.19])
    assert b[-1][0] == 600 and b[-1][1] == pytest.approx(0.285)
    assert [v for _, v in scalars(root / "a", EXP, "train/episode_cost")] == [1.0, 1.0]
    checkpoint = torch.load(root / "b" / "ppo.pt", weights_only=True)
    assert checkpoint["weights"]["constraint"]["multiplier"] == pytest.approx(0.285)
    assert checkpoint["config"]["constraint"]["enabled"] is True
    snapshot = torch.load(root / "b" / "snapshots" / "ppo_00000600.pt", weights_only=True)
    assert snapshot["obs_dim"] == 4  # cos, sin, angular speed, t / T
    actor, _ = load_ppo(root / "b" / "snapshots" / "ppo_00000600.pt")  # a snapshot is a PPO checkpoint
    with torch.no_grad():
        assert actor(TensorDict(observation=torch.zeros(2, 4), batch_size=[2]))["action"].shape == (2, 1)


def test_the_goal_box_is_required(tmp_path):
    err = script_error("train_ppo.py", *TINY, "constraint.goal_center=[]", f"hydra.run.dir={tmp_path}")
    assert "constraint.enabled=true needs the goal box" in err.splitlines()[-1]
