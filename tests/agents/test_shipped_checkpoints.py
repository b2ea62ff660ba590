"""The shipped Hopper-v5 TD3/PPO pair: hash-checked, the right shapes, reproducible actions."""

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
    assert payload["frames"] >= 300_000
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
