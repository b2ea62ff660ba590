"""load_agent dispatches on the checkpoint's algorithm; agent_algo reads it."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import TwinQValue
from torchrl_multicalf.agents import agent_algo, load_agent, load_ppo, load_td3
from torchrl_multicalf.agents.checkpoint import CheckpointError

CHECKPOINTS = Path(__file__).resolve().parents[2] / "checkpoints"
OBS = torch.linspace(-0.5, 0.5, 22).reshape(2, 11)


def outputs(actor, value):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        td = actor(TensorDict(observation=OBS.clone(), batch_size=[2]))
        return td["action"], value(td).get(value.out_keys[0])


@pytest.mark.parametrize(("name", "loader"), [("td3.pt", load_td3), ("ppo.pt", load_ppo)])
def test_same_modules_as_the_algorithm_loader(name, loader):
    path = CHECKPOINTS / "hopper-v5" / name
    assert agent_algo(path) == name.removesuffix(".pt")
    got, expected = outputs(*load_agent(path)), outputs(*loader(path))
    for a, b in zip(got, expected, strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_reduce_reaches_td3():
    _, value = load_agent(CHECKPOINTS / "hopper-v5" / "td3.pt", reduce="max")
    assert isinstance(value, TwinQValue) and value.reduce == "max"


def test_checks_reach_the_loader():
    with pytest.raises(CheckpointError, match="Pendulum-v1"):
        load_agent(CHECKPOINTS / "hopper-v5" / "ppo.pt", env_id="Pendulum-v1")


def test_a_fitted_value_is_refused():
    with pytest.raises(CheckpointError, match=r"holds a 'value' model; load_agent expects 'td3' or 'ppo'"):
        load_agent(CHECKPOINTS / "pendulum-v1" / "energy_value.pt")
