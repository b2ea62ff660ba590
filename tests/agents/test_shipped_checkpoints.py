"""The shipped checkpoints (Hopper-v5 TD3/PPO pair, Pendulum-v1 TD3): hash-checked, right shapes, reproducible."""

from __future__ import annotations

import re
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
EVERY_SHIPPED = sorted(SHIPPED.parent.rglob("*.pt"))
# a POSIX or Windows absolute path, a home folder, or a machine's usual work folders anywhere in a string
MACHINE_PATH = re.compile(r"^(/|~|[A-Za-z]:[\\/])|/(home|root|Users|work|tmp|runs)/")
OBS = torch.tensor([[1.25, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0]])


def deterministic(module):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        return module(TensorDict(observation=OBS.clone(), batch_size=[1]))


@pytest.mark.parametrize("name", ["td3.pt", "ppo.pt"])
def test_hash_listed_and_matching(name):
    assert verify_sha256(SHIPPED / name) is True


def strings(obj, where=""):
    """Every string in a checkpoint payload (keys and values), with where it sits."""
    if isinstance(obj, str):
        yield where, obj
    elif isinstance(obj, dict):
        for key, value in obj.items():
            if isinstance(key, str):
                yield f"{where}[key]", key
            yield from strings(value, f"{where}.{key}")
    elif isinstance(obj, (list, tuple)):
        for i, value in enumerate(obj):
            yield from strings(value, f"{where}.{i}")


def test_every_shipped_checkpoint_is_checked():
    # hopper-v5: td3, ppo and 46 ladder rungs; pendulum-v1: td3 and energy_value; the control tasks' fallback values
    assert len(EVERY_SHIPPED) == 54
    assert {p.relative_to(SHIPPED.parent).as_posix() for p in EVERY_SHIPPED if "ladder" not in p.parts} == {
        "hopper-v5/td3.pt",
        "hopper-v5/ppo.pt",
        "pendulum-v1/td3.pt",
        "pendulum-v1/energy_value.pt",
        "fallback_values/pendulum_energy_swing_up_value.pt",
        "fallback_values/cartpole_swing_up_value.pt",
        "fallback_values/contaminated_zone_auv_value.pt",
        "fallback_values/treasure_collecting_robot_value.pt",
    }


@pytest.mark.parametrize("path", EVERY_SHIPPED, ids=lambda p: p.relative_to(SHIPPED.parent).as_posix())
def test_no_machine_paths(path):
    payload = torch.load(path, map_location="cpu", weights_only=True)
    found = [(where, text) for where, text in strings(payload) if MACHINE_PATH.search(text)]
    assert found == []
    assert verify_sha256(path) is True


def test_machine_path_pattern():
    hits = ["/work/ladder/outputs/ladder/td3_s2/td3.pt", "C:\\Users\\me\\td3.pt", "~/td3.pt", "x/runs/td3.buffer"]
    misses = ["outputs/ladder/td3_s2/td3.pt", "td3.pt", "Hopper-v5", "relu", "snapshots"]
    assert [bool(MACHINE_PATH.search(s)) for s in hits + misses] == [True] * 4 + [False] * 5


def test_shipped_hopper_td3_is_weights_only():
    # its train_state named a replay-buffer folder on the build machine; a release checkpoint is weights only
    payload = read_checkpoint(SHIPPED / "td3.pt", algo="td3")
    assert "train_state" not in payload
    assert sorted(payload["weights"]) == ["actor", "qvalue"]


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
    # the TD3 base of studies/guarantees/verify.py task=pendulum: 20k frames of the project's own TD3 recipe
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
