"""Checkpoint files: atomic writes, weights_only reads, hash checks and clear errors."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch

from torchrl_multicalf.agents.checkpoint import (
    CheckpointError,
    read_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
    sha256_of,
    verify_sha256,
)


def minimal(algo="td3"):
    return {
        "algo": algo,
        "env_id": "X-v0",
        "frames": 3,
        "obs_dim": 2,
        "action_low": -torch.ones(1),
        "action_high": torch.ones(1),
        "network": {"hidden_sizes": [4], "activation": "relu"},
        "weights": {},
    }


class TestCheckpointIO:
    def test_round_trip(self, tmp_path):
        path = save_checkpoint(tmp_path / "a.pt", minimal())
        payload = read_checkpoint(path, algo="td3")
        assert payload["frames"] == 3 and payload["format_version"] == 1

    def test_atomic_write_keeps_previous_on_failure(self, tmp_path):
        path = save_checkpoint(tmp_path / "a.pt", minimal())
        before = path.read_bytes()

        class Boom:
            def __reduce__(self):
                raise RuntimeError("disk full")

        with pytest.raises(RuntimeError, match="disk full"):
            save_checkpoint(path, {**minimal(), "bad": Boom()})
        assert path.read_bytes() == before
        assert os.listdir(tmp_path) == ["a.pt"]  # no temp file left behind

    def test_missing_file(self, tmp_path):
        with pytest.raises(CheckpointError, match=r"nope.pt' does not exist"):
            read_checkpoint(tmp_path / "nope.pt")

    def test_corrupt_file(self, tmp_path):
        path = save_checkpoint(tmp_path / "a.pt", minimal())
        path.write_bytes(path.read_bytes()[:100])
        with pytest.raises(CheckpointError, match=r"a.pt' could not be read with torch.load\(weights_only=True\)"):
            read_checkpoint(path)

    def test_foreign_file(self, tmp_path):
        torch.save({"state_dict": {}}, tmp_path / "f.pt")
        with pytest.raises(CheckpointError, match="is not a torchrl-multicalf checkpoint"):
            read_checkpoint(tmp_path / "f.pt")

    def test_code_is_never_loaded(self, tmp_path):
        torch.save({"format": "torchrl-multicalf-checkpoint", "obj": torch.nn.Linear(1, 1)}, tmp_path / "m.pt")
        with pytest.raises(CheckpointError, match="weights_only=True"):
            read_checkpoint(tmp_path / "m.pt")

    def test_wrong_algo(self, tmp_path):
        path = save_checkpoint(tmp_path / "a.pt", minimal("ppo"))
        with pytest.raises(CheckpointError, match="holds a 'ppo' agent; expected 'td3'"):
            read_checkpoint(path, algo="td3")

    def test_missing_entries(self, tmp_path):
        payload = minimal()
        del payload["weights"], payload["obs_dim"]
        path = save_checkpoint(tmp_path / "a.pt", payload)
        with pytest.raises(CheckpointError, match=r"lacks required entries \['obs_dim', 'weights'\]"):
            read_checkpoint(path)

    def test_hash_mismatch(self, tmp_path):
        path = save_checkpoint(tmp_path / "a.pt", minimal())
        (tmp_path / "SHA256SUMS").write_text("0" * 64 + "  a.pt\n")
        with pytest.raises(CheckpointError, match="does not match .*SHA256SUMS"):
            read_checkpoint(path)

    def test_hash_match(self, tmp_path):
        path = save_checkpoint(tmp_path / "a.pt", minimal())
        (tmp_path / "SHA256SUMS").write_text(f"{sha256_of(path)}  a.pt\n")
        assert verify_sha256(path) is True
        assert read_checkpoint(path)["frames"] == 3

    def test_rng_round_trip(self, tmp_path):
        import numpy as np

        state = rng_state()
        path = save_checkpoint(tmp_path / "r.pt", {**minimal(), "rng": state})
        a = (torch.rand(3), np.random.rand(3))
        set_rng_state(read_checkpoint(path)["rng"])
        b = (torch.rand(3), np.random.rand(3))
        assert torch.equal(a[0], b[0]) and (a[1] == b[1]).all()


class TestForeignCheckpoints:
    def test_env_id_and_shapes_named(self):
        from torchrl_multicalf.agents.loaders import load_td3

        with pytest.raises(
            CheckpointError,
            match=r"trained with env_id='Hopper-v5', obs_dim=11, action_dim=3; asked for env_id='Walker2d-v5', "
            r"obs_dim=17, action_dim=6",
        ):
            load_td3("checkpoints/hopper-v5/td3.pt", env_id="Walker2d-v5", obs_dim=17, action_dim=6)

    def test_matching_checks_pass(self):
        from torchrl_multicalf.agents.loaders import load_ppo

        path = "checkpoints/hopper-v5/ppo.pt"
        actor, value = load_ppo(path, env_id="Hopper-v5", obs_dim=11, action_dim=3)
        # the checks pass and change nothing: the modules hold exactly the checkpoint's statistics and weights
        payload = read_checkpoint(path, algo="ppo")
        norm, weights = payload["obs_norm"], payload["weights"]
        for module, name in ((actor, "actor"), (value, "value")):
            expected = {"module.0.loc": norm["loc"], "module.0.scale": norm["scale"]}
            expected |= {f"module.1.{k}": v for k, v in weights[name].items()}
            got = module.state_dict()
            assert list(got) == list(expected), name
            for key, tensor in expected.items():
                assert torch.equal(got[key], tensor), (name, key)
        assert actor.in_keys == value.in_keys == ["observation"] and value.out_keys == ["state_value"]

    def test_sha256_argument(self, tmp_path):
        import shutil

        from torchrl_multicalf.agents.checkpoint import sha256_of
        from torchrl_multicalf.agents.loaders import load_ppo

        copy = tmp_path / "ppo.pt"
        shutil.copy("checkpoints/hopper-v5/ppo.pt", copy)
        load_ppo(copy, sha256=sha256_of(copy).upper())
        with pytest.raises(CheckpointError, match=r"does not match the given sha256: expected 0{64}, got [0-9a-f]{64}"):
            load_ppo(copy, sha256="0" * 64)


def test_rng_state_is_torchrls_and_old_format_still_restores():
    import random

    import numpy as np

    state = rng_state()
    assert {"python", "torch_cpu", "numpy"} <= set(state)
    # the first round's format (kept in older checkpoints) still restores
    np_state = np.random.get_state()
    old = {
        "torch": torch.get_rng_state(),
        "numpy": {
            "keys": torch.from_numpy(np_state[1].astype(np.int64)),
            "pos": int(np_state[2]),
            "has_gauss": int(np_state[3]),
            "cached_gaussian": float(np_state[4]),
        },
        "python": list(random.getstate()[1]),
        "python_version": random.getstate()[0],
    }
    a, b, c = torch.rand(2), np.random.rand(), random.random()
    set_rng_state(old)
    assert torch.equal(torch.rand(2), a) and np.random.rand() == b and random.random() == c


def test_snapshot_frames_reads_write_snapshots_names(tmp_path):
    from torchrl_multicalf.agents.checkpoint import snapshot_frames, write_snapshot

    path = write_snapshot(tmp_path, {"algo": "ppo", "frames": 4096, "train_state": {}})
    assert path.name == "ppo_00004096.pt" and snapshot_frames(path) == 4096
    assert snapshot_frames(Path("run/snapshots/td3_00170000.pt")) == 170000
    with pytest.raises(ValueError, match=r"not a snapshot name \(\{td3,ppo\}_<frames>.pt\): td3.pt"):
        snapshot_frames(Path("td3.pt"))
