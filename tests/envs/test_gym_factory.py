"""make_gym_env: the standard transforms in order, truncation, batching, seeding, gym_kwargs, validation."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import (
    DoubleToFloat,
    GymEnv,
    GymWrapper,
    InitTracker,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    TransformedEnv,
)

from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.gym_batch_env import GymBatchEnv
from torchrl_multicalf.keys import make_state_primer
from torchrl_multicalf.testing import ConstantActor

ZERO = ConstantActor([0.0])  # Pendulum-v1 has a 1-d torque


class TestMakeGymEnv:
    def test_transforms_in_order(self):
        primer = make_state_primer()
        env = make_gym_env("Pendulum-v1", extra_transforms=[primer])
        assert [type(t) for t in env.transform] == [DoubleToFloat, StepCounter, InitTracker, RewardSum, type(primer)]
        assert env.transform[-1] is primer
        assert type(env.base_env) is GymEnv and env.batch_size == torch.Size([])

    def test_truncation_and_episode_entries(self):
        env = make_gym_env("Pendulum-v1", max_episode_steps=5, seed=0)
        ro = env.rollout(7, ZERO, break_when_any_done=False)
        assert ro["next", "step_count"].flatten().tolist() == [1, 2, 3, 4, 5, 1, 2]
        assert ro["next", "truncated"].flatten().tolist() == [False] * 4 + [True, False, False]
        assert ro["next", "done"].flatten().tolist() == [False] * 4 + [True, False, False]
        assert ro["is_init"].flatten().tolist() == [True, False, False, False, False, True, False]
        # RewardSum restarts with the episode
        reward = ro["next", "reward"].flatten()
        expected = torch.cat([reward[:5].cumsum(0), reward[5:].cumsum(0)])
        assert torch.allclose(ro["next", "episode_reward"].flatten(), expected, rtol=1e-6, atol=0)

    def test_no_truncation(self):
        # max_episode_steps=None leaves only Gymnasium's own limit (Pendulum: 200 steps)
        env = make_gym_env("Pendulum-v1", max_episode_steps=None, seed=0)
        ro = env.rollout(201, ZERO, break_when_any_done=False)
        assert ro["next", "done"].flatten().nonzero().flatten().tolist() == [199]

    def test_gym_kwargs_reach_gymnasium(self):
        env = make_gym_env("Pendulum-v1", max_episode_steps=50, gym_kwargs={"max_episode_steps": 3}, seed=0)
        ro = env.rollout(4, ZERO, break_when_any_done=False)
        assert ro["next", "step_count"].flatten().tolist() == [1, 2, 3, 1]
        assert ro["next", "truncated"].flatten().tolist() == [False, False, True, False]

    def test_seed_gives_the_same_episodes(self):
        def observations(seed):
            return make_gym_env("Pendulum-v1", num_envs=2, max_episode_steps=10, seed=seed).rollout(10, ZERO)[
                "observation"
            ]

        first = observations(0)
        assert torch.equal(observations(0), first)
        assert not torch.equal(observations(1)[:, 0], first[:, 0])
        assert not torch.equal(first[0, 0], first[1, 0])  # the sub-envs start from different states

    @pytest.mark.mujoco
    def test_mujoco_observations_become_float32(self):
        env = make_gym_env("Hopper-v5", max_episode_steps=5, seed=0)
        assert env.base_env.observation_spec["observation"].dtype == torch.float64
        assert env.observation_spec["observation"].dtype == torch.float32
        assert env.rollout(2)["observation"].dtype == torch.float32

    def test_serial(self):
        env = make_gym_env("Pendulum-v1", num_envs=3)
        assert type(env.base_env) is SerialEnv
        assert env.batch_size == torch.Size([3])

    def test_parallel(self):
        env = make_gym_env("Pendulum-v1", num_envs=2, batch_mode="parallel")
        assert type(env.base_env) is ParallelEnv
        assert env.batch_size == torch.Size([2])
        env.close(raise_if_closed=False)

    def test_vector(self):
        env = make_gym_env("Pendulum-v1", num_envs=3, batch_mode="vector")
        assert type(env.base_env) is GymBatchEnv
        assert [type(t) for t in env.transform] == [DoubleToFloat, StepCounter, InitTracker, RewardSum]

    @pytest.mark.parametrize("kwargs", [{"bookkeeping": False}, {"simulator_state": True}])
    def test_vector_refuses_lean_and_simulator_state(self, kwargs):
        with pytest.raises(ValueError, match=r"batch_mode='vector' runs with the standard transforms"):
            make_gym_env("Pendulum-v1", num_envs=2, batch_mode="vector", **kwargs)

    @pytest.mark.parametrize("num_envs", [0, -1, 2.0, "2"])
    def test_invalid_num_envs(self, num_envs):
        with pytest.raises(ValueError, match=rf"num_envs must be a positive int; got {num_envs!r}\."):
            make_gym_env("Pendulum-v1", num_envs=num_envs)

    def test_invalid_batch_mode(self):
        with pytest.raises(ValueError, match=r"batch_mode must be 'serial', 'parallel' or 'vector'; got 'threads'\."):
            make_gym_env("Pendulum-v1", num_envs=2, batch_mode="threads")  # type: ignore[arg-type]


class TestMakeGymEnvWithoutBookkeeping:
    """bookkeeping=False: the same tensors without the four transforms (the training collectors' env)."""

    @pytest.mark.mujoco
    @pytest.mark.parametrize("num_envs", [1, 2])
    def test_same_tensors_as_the_standard_env(self, num_envs):
        # Hopper-v5: float64 observations cast in Gymnasium; random actions fall often, so resets are covered
        def rollout(bookkeeping):
            env = make_gym_env("Hopper-v5", num_envs=num_envs, max_episode_steps=30, seed=3, bookkeeping=bookkeeping)
            torch.manual_seed(0)
            return env.rollout(80, break_when_any_done=False)

        lean, standard = rollout(False), rollout(True)
        assert lean["next", "done"].sum() >= 3 * num_envs  # episodes end inside the rollout
        assert lean["next", "truncated"].any()  # the 30-step horizon is reached
        for key in ["action", "observation", ("next", "observation"), ("next", "reward"), ("next", "done")]:
            assert lean[key].dtype == standard[key].dtype
            assert torch.equal(lean[key], standard[key]), key
        for key in [("next", "terminated"), ("next", "truncated")]:
            assert torch.equal(lean[key], standard[key]), key
        assert set(lean["next"].keys()) == {"observation", "reward", "done", "terminated", "truncated"}

    @pytest.mark.mujoco
    def test_mujoco_observations_become_float32_in_gymnasium(self):
        env = make_gym_env("Hopper-v5", seed=0, bookkeeping=False)
        assert type(env) is GymWrapper  # nothing to wrap it in
        assert env.observation_spec["observation"].dtype == torch.float32
        assert env.rollout(2)["observation"].dtype == torch.float32

    @pytest.mark.parametrize(
        ("max_episode_steps", "gym_kwargs", "end"),
        [
            (5, None, 4),  # below Gymnasium's 200: ours
            (300, None, 199),  # above it: Gymnasium's, as StepCounter on top of it would give
            (None, None, 199),
            (300, {"max_episode_steps": 250}, 249),  # a lifted Gymnasium limit
            (100, {"max_episode_steps": 250}, 99),
        ],
    )
    def test_horizon_is_the_one_stepcounter_would_cut_at(self, max_episode_steps, gym_kwargs, end):
        def first_end(bookkeeping):
            env = make_gym_env(
                "Pendulum-v1",
                max_episode_steps=max_episode_steps,
                gym_kwargs=gym_kwargs,
                seed=0,
                bookkeeping=bookkeeping,
            )
            ro = env.rollout(end + 2, ZERO, break_when_any_done=False)
            return ro["next", "done"].flatten().nonzero().flatten().tolist()

        assert first_end(False) == first_end(True) == [end]

    def test_extra_transforms_still_apply(self):
        primer = make_state_primer()
        env = make_gym_env("Pendulum-v1", extra_transforms=[primer], bookkeeping=False)
        assert isinstance(env, TransformedEnv) and list(env.transform) == [primer]
        assert type(env.base_env) is GymWrapper

    def test_batched(self):
        env = make_gym_env("Pendulum-v1", num_envs=2, bookkeeping=False)
        assert type(env) is SerialEnv and env.batch_size == torch.Size([2])

    @pytest.mark.parametrize("bookkeeping", [0, "false", None])
    def test_invalid_bookkeeping(self, bookkeeping):
        with pytest.raises(TypeError, match=rf"bookkeeping must be a bool; got {bookkeeping!r}\."):
            make_gym_env("Pendulum-v1", bookkeeping=bookkeeping)
