"""The shipped Pendulum energy-controller value fit."""

from __future__ import annotations

from pathlib import Path

import torch
from tensordict import TensorDict

from torchrl_multicalf.agents.checkpoint import read_checkpoint, verify_sha256
from torchrl_multicalf.agents.loaders import load_value

PATH = Path(__file__).resolve().parents[2] / "checkpoints" / "pendulum-v1" / "energy_value.pt"


def test_shipped_fit_quality():
    assert verify_sha256(PATH) is True
    fit = read_checkpoint(PATH, algo="value")["fit"]
    assert fit["validation_r2"] > 0.95
    assert fit["samples"] == 64 * 8 * 200


def test_value_orders_states_by_energy():
    value = load_value(PATH)
    thetas = torch.tensor([0.0, 0.5, 1.5, 3.0])  # from upright towards hanging, at rest
    obs = torch.stack([thetas.cos(), thetas.sin(), torch.zeros(4)], -1)
    with torch.no_grad():
        v = value(TensorDict(observation=obs, batch_size=[4]))["state_value"].flatten()
    assert bool((v[:-1] > v[1:]).all()), v
