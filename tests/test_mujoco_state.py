"""MuJoCo's integration state read from a Gymnasium MujocoEnv, whichever wrapper holds it."""

from __future__ import annotations

import gymnasium as gym
import mujoco
import numpy as np
import pytest
from torchrl.envs import GymEnv, TransformedEnv

from torchrl_multicalf.mujoco_state import mujoco_env, read_state, state_spec

pytestmark = pytest.mark.mujoco


def test_state_spec_is_the_integration_state():
    assert state_spec() == mujoco.mjtState.mjSTATE_INTEGRATION


def test_mujoco_env_through_every_wrapper():
    hopper = gym.make("Hopper-v5")
    assert mujoco_env(hopper) is hopper.unwrapped
    torchrl_env = GymEnv("Hopper-v5")
    assert type(mujoco_env(torchrl_env)).__name__ == "HopperEnv"
    assert mujoco_env(TransformedEnv(torchrl_env)) is mujoco_env(torchrl_env)


def test_not_mujoco_is_a_clear_error():
    with pytest.raises(TypeError, match="expected a Gymnasium MuJoCo env .* got PendulumEnv"):
        mujoco_env(gym.make("Pendulum-v1"))


def test_read_state_restores_exactly():
    hopper = gym.make("Hopper-v5").unwrapped
    hopper.reset(seed=0)
    state = read_state(hopper)
    assert state.dtype == np.float64 and state.shape == (58,) and state[0] == hopper.data.time
    hopper.step(np.ones(3))
    mujoco.mj_setState(hopper.model, hopper.data, state, state_spec())
    assert np.array_equal(read_state(hopper), state)
