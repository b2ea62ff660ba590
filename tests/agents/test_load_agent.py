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


@pytest.mark.mujoco
@pytest.mark.parametrize("loader", ["td3", "ppo", "agent"])
def test_a_hopper_checkpoint_in_a_walker_env_names_both(loader):
    # it failed at the first network call: "mat1 and mat2 shapes cannot be multiplied (4x17 and 11x256)"
    from torchrl_multicalf.envs import make_gym_env

    path = CHECKPOINTS / "hopper-v5" / ("ppo.pt" if loader == "ppo" else "td3.pt")
    load = {"td3": load_td3, "ppo": load_ppo, "agent": load_agent}[loader]
    env = make_gym_env("Walker2d-v5", num_envs=4)
    message = (
        f"checkpoint '{path}' was trained on Hopper-v5 (observation size 11, action size 3); the env given, "
        "Walker2d-v5 (SerialEnv), has observation size 17 and action size 6. Load a checkpoint trained on this env, "
        "or build the env the checkpoint was trained on."
    )
    with pytest.raises(CheckpointError) as info:
        load(path, env=env)
    assert str(info.value) == message
    actor, _ = load(path, env=make_gym_env("Hopper-v5", num_envs=2))  # the right env passes
    assert actor is not None


@pytest.mark.parametrize("loader, path", [("load_td3", "td3.pt"), ("load_ppo", "ppo.pt")])
def test_a_wrong_observation_is_named_at_the_first_call(loader, path):
    from tensordict import TensorDict

    import torchrl_multicalf.agents.loaders as loaders

    actor, value = getattr(loaders, loader)(f"checkpoints/hopper-v5/{path}")
    good = TensorDict(observation=torch.zeros(4, 11), batch_size=[4])
    assert actor(good.clone())["action"].shape == (4, 3)
    for obs, got in (
        (torch.zeros(4, 11, 1), r"\[4, 11, 1\] in torch.float32"),
        (torch.zeros(4, 11).double(), "float64"),
    ):
        bad = TensorDict(observation=obs, batch_size=[4])
        for module, role in ((actor, "actor"), (value, "critic")):
            with pytest.raises(
                ValueError,
                match=(
                    rf"the {role} of checkpoint .*{path}' \(trained on Hopper-v5\) takes .*\[\*batch, 11\] in float32; "
                    rf"it got .*{got}"
                ),
            ):
                module(bad.clone())
