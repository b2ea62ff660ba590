"""SimulatorState: the MuJoCo integration state as a float64 entry, per sub-env; make_gym_env(simulator_state=True)."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import Compose, DoubleToFloat, GymEnv, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.simulator_state import (
    SIMULATOR_STATE_KEY,
    SimulatorState,
    mujoco_env,
    read_state,
    state_spec,
)
from torchrl_multicalf.testing import ConstantActor

pytestmark = pytest.mark.mujoco

HOPPER_STATE_SIZE = 58  # time 1, qpos 6, qvel 6, qacc_warmstart 6, ctrl 3, qfrc_applied 6, xfrc_applied 5 x 6


@pytest.fixture(autouse=True)
def one_thread():
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(threads)


class TestSimulatorState:
    def test_entry_is_the_integration_state(self):
        env = TransformedEnv(GymEnv("Hopper-v5"), SimulatorState())
        td = env.reset(seed=0)
        hopper = mujoco_env(env)
        assert mujoco.mj_stateSize(hopper.model, state_spec()) == HOPPER_STATE_SIZE
        assert td[SIMULATOR_STATE_KEY].dtype == torch.float64
        assert np.array_equal(td[SIMULATOR_STATE_KEY].numpy(), read_state(hopper))
        assert np.array_equal(td[SIMULATOR_STATE_KEY][1:7].numpy(), hopper.data.qpos)
        assert np.array_equal(td[SIMULATOR_STATE_KEY][7:13].numpy(), hopper.data.qvel)
        td = env.step(ConstantActor([0.5, -0.5, 0.2])(td))
        assert np.array_equal(td["next", SIMULATOR_STATE_KEY].numpy(), read_state(hopper))
        assert td["next", SIMULATOR_STATE_KEY][0].item() == pytest.approx(hopper.dt)  # the time: one env step
        assert td["next", SIMULATOR_STATE_KEY][19:22].tolist() == pytest.approx([0.5, -0.5, 0.2])  # ctrl

    def test_restored_simulator_steps_identically(self):
        env = TransformedEnv(GymEnv("Hopper-v5"), SimulatorState())
        td = env.rollout(7, ConstantActor([0.3, 0.1, -0.2]))[-1]
        state = td["next", SIMULATOR_STATE_KEY].numpy()
        copy = mujoco_env(GymEnv("Hopper-v5"))
        mujoco.mj_setState(copy.model, copy.data, state, state_spec())
        action = np.array([0.3, 0.1, -0.2], dtype=np.float32)
        copy.step(action)
        real = env.step(env.step_mdp(td).set("action", torch.from_numpy(action)))
        assert np.array_equal(read_state(copy), real["next", SIMULATOR_STATE_KEY].numpy())

    def test_check_env_specs_single(self):
        check_env_specs(TransformedEnv(GymEnv("Hopper-v5"), SimulatorState()), seed=0)

    def test_check_env_specs_in_compose(self):
        env = TransformedEnv(GymEnv("Hopper-v5"), Compose(SimulatorState(), DoubleToFloat(in_keys=["observation"])))
        check_env_specs(env, seed=0)
        assert env.rollout(2)[SIMULATOR_STATE_KEY].dtype == torch.float64

    def test_custom_state_key(self):
        env = TransformedEnv(GymEnv("Hopper-v5"), SimulatorState(state_key=("sim", "state")))
        assert env.reset(seed=0)["sim", "state"].shape == (HOPPER_STATE_SIZE,)

    def test_no_parent_is_a_clear_error(self):
        with pytest.raises(RuntimeError, match="has no parent env: use it inside"):
            SimulatorState()._simulator()

    def test_not_mujoco_is_a_clear_error(self):
        with pytest.raises(TypeError, match="expected a Gymnasium MuJoCo env .* got PendulumEnv"):
            TransformedEnv(GymEnv("Pendulum-v1"), SimulatorState()).observation_spec  # noqa: B018

    def test_in_a_replay_buffer(self):
        env = make_gym_env("Hopper-v5", num_envs=2, seed=0, simulator_state=True)
        rollout = env.rollout(4)
        buffer = ReplayBuffer(storage=LazyTensorStorage(16))
        buffer.extend(rollout.reshape(-1))
        assert torch.equal(buffer[:][SIMULATOR_STATE_KEY], rollout.reshape(-1)[SIMULATOR_STATE_KEY])


class TestMakeGymEnvSimulatorState:
    @pytest.mark.parametrize("num_envs", [1, 3])
    @pytest.mark.parametrize("bookkeeping", [True, False])
    def test_specs_and_dtypes(self, num_envs, bookkeeping):
        env = make_gym_env("Hopper-v5", num_envs=num_envs, seed=0, simulator_state=True, bookkeeping=bookkeeping)
        check_env_specs(env)
        rollout = env.rollout(3)
        batch = (num_envs,) if num_envs > 1 else ()
        assert rollout[SIMULATOR_STATE_KEY].shape == (*batch, 3, HOPPER_STATE_SIZE)
        assert rollout[SIMULATOR_STATE_KEY].dtype == torch.float64
        assert rollout["observation"].dtype == torch.float32

    def test_each_sub_env_writes_its_own_state(self):
        env = make_gym_env("Hopper-v5", num_envs=3, seed=0, simulator_state=True)
        td = env.rollout(5, break_when_any_done=False)[:, -1]
        for i, sub_env in enumerate(env.base_env._envs):
            assert np.array_equal(td["next", SIMULATOR_STATE_KEY][i].numpy(), read_state(mujoco_env(sub_env)))
        assert not torch.equal(td["next", SIMULATOR_STATE_KEY][0], td["next", SIMULATOR_STATE_KEY][1])

    def test_same_observations_as_without(self):
        with_state = make_gym_env("Hopper-v5", num_envs=2, seed=0, simulator_state=True)
        without = make_gym_env("Hopper-v5", num_envs=2, seed=0)
        actor = ConstantActor([0.2, -0.1, 0.4])
        a, b = with_state.rollout(5, actor), without.rollout(5, actor)
        assert torch.equal(a["next", "observation"], b["next", "observation"])
        assert torch.equal(a["next", "reward"], b["next", "reward"])

    @pytest.mark.slow
    def test_parallel(self):
        env = make_gym_env("Hopper-v5", num_envs=2, batch_mode="parallel", seed=0, simulator_state=True)
        try:
            check_env_specs(env)
            rollout = env.rollout(4, ConstantActor([0.2, -0.1, 0.4]))
            state = rollout["next", SIMULATOR_STATE_KEY]
            # Hopper-v5's observation is qpos[1:] then clip(qvel, -10, 10): the workers' states are their own
            assert torch.equal(rollout["next", "observation"][..., :5], state[..., 2:7].float())
            assert torch.equal(rollout["next", "observation"][..., 5:], state[..., 7:13].clamp(-10, 10).float())
            assert not torch.equal(state[0], state[1])
        finally:
            env.close()

    def test_not_a_bool(self):
        with pytest.raises(TypeError, match="simulator_state must be a bool; got 'yes'"):
            make_gym_env("Hopper-v5", simulator_state="yes")
