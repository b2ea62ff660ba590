"""The shipped checkpoints (Hopper-v5 TD3/PPO pair, Pendulum-v1 TD3): hash-checked, right shapes, reproducible."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf.agents.checkpoint import CheckpointError, read_checkpoint, verify_sha256
from torchrl_multicalf.agents.loaders import load_ppo, load_td3

SHIPPED = Path(__file__).resolve().parents[2] / "checkpoints" / "hopper-v5"
PENDULUM_TD3 = SHIPPED.parent / "pendulum-v1" / "td3.pt"
OBS = torch.tensor([[1.25, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0]])


def deterministic(module):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        return module(TensorDict(observation=OBS.clone(), batch_size=[1]))


@pytest.mark.parametrize("name", ["td3.pt", "ppo.pt"])
def test_hash_listed_and_matching(name):
    assert verify_sha256(SHIPPED / name) is True


def test_td3_shapes_and_action():
    payload = read_checkpoint(SHIPPED / "td3.pt", algo="td3")
    assert payload["env_id"] == "Hopper-v5" and payload["obs_dim"] == 11
    assert payload["frames"] == 550_000  # the resumed run's checkpoint (docs/results/training.md)
    actor, value = load_td3(SHIPPED / "td3.pt")
    out = deterministic(actor)
    assert out["action"].shape == (1, 3)
    assert bool((out["action"].abs() <= 1).all())
    again = deterministic(actor)
    assert torch.equal(out["action"], again["action"])
    q = value(out)["state_action_value"]
    assert q.shape == (1, 1) and bool(torch.isfinite(q).all())


def test_ppo_shapes_and_action():
    payload = read_checkpoint(SHIPPED / "ppo.pt", algo="ppo")
    assert payload["frames"] >= 1_000_000
    assert payload["obs_norm"]["loc"].shape == (11,)
    actor, value = load_ppo(SHIPPED / "ppo.pt")
    out = deterministic(actor)
    assert out["action"].shape == (1, 3)
    assert torch.equal(out["action"], deterministic(actor)["action"])
    assert value(TensorDict(observation=OBS.clone(), batch_size=[1]))["state_value"].shape == (1, 1)


def test_corrupted_copy_fails_the_hash(tmp_path):
    shutil.copy(SHIPPED / "SHA256SUMS", tmp_path / "SHA256SUMS")
    data = bytearray((SHIPPED / "td3.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (tmp_path / "td3.pt").write_bytes(bytes(data))
    with pytest.raises(CheckpointError, match="does not match .*SHA256SUMS"):
        load_td3(tmp_path / "td3.pt")


def test_pendulum_td3_base():
    # the TD3 base of scripts/verify_guarantees.py task=pendulum: 20k frames of the project's own TD3 recipe
    assert verify_sha256(PENDULUM_TD3) is True
    payload = read_checkpoint(PENDULUM_TD3, algo="td3")
    assert payload["env_id"] == "Pendulum-v1" and payload["obs_dim"] == 3 and payload["frames"] == 20_000
    assert payload["train_state"]["eval_history"][-1][0] == 20_000
    actor, value = load_td3(PENDULUM_TD3)
    upright_and_down = TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]), batch_size=[2])
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        out = value(actor(upright_and_down))
    assert out["action"].shape == (2, 1) and bool((out["action"].abs() <= 2).all())  # Pendulum-v1 torque bound
    q = out["state_action_value"].squeeze(-1)
    # a trained critic: upright at rest is worth more than hanging at rest (about 5 vs -250 here)
    assert q[0] > q[1] + 100
