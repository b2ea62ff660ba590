"""GymBatchEnv: equal to a SerialEnv of GymEnv bit for bit (seeds, steps, partial resets), specs, validation."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import GymEnv, SerialEnv, TransformedEnv, check_env_specs

from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.gym_batch_env import GymBatchEnv


class _Replay:
    """A policy that writes pre-drawn actions, one time step a call."""

    def __init__(self, actions: torch.Tensor) -> None:
        self.actions, self.t = actions, 0

    def __call__(self, td):
        td["action"] = self.actions[:, self.t]
        self.t += 1
        return td


def _assert_equal(a, b) -> None:
    assert set(a.keys(True, True)) == set(b.keys(True, True))
    for key in a.keys(True, True):
        x, y = a[key], b[key]
        assert x.dtype == y.dtype and x.shape == y.shape, key
        assert torch.equal(x, y), key


class TestGymBatchEnv:
    @pytest.mark.mujoco
    def test_equals_serial_env_with_resets(self):
        # random actions make Hopper fall within tens of steps; the 40-step horizon truncates the rest:
        # both kinds of partial reset happen inside the 120 steps
        serial, vector = self.rollouts("Hopper-v5", 3, max_episode_steps=40)
        _assert_equal(serial, vector)
        terminated, truncated = serial["next", "terminated"].sum().item(), serial["next", "truncated"].sum().item()
        assert terminated > 0 and truncated > 0  # both reset paths ran

    def test_equals_serial_env_with_gym_kwargs(self):
        # Pendulum-v1: float32 observations, float64 rewards; Gymnasium's own limit (gym_kwargs) truncates at 30
        serial, vector = self.rollouts("Pendulum-v1", 1, max_episode_steps=None, gym_kwargs={"max_episode_steps": 30})
        _assert_equal(serial, vector)
        assert serial["next", "truncated"].sum().item() == 5 * 4  # every sub-env, at steps 30, 60, 90 and 120

    @staticmethod
    def rollouts(env_name: str, action_dim: int, **kwargs):
        torch.manual_seed(0)
        actions = torch.rand(5, 120, action_dim) * 2 - 1
        out = []
        for mode in ("serial", "vector"):
            env = make_gym_env(env_name, num_envs=5, batch_mode=mode, seed=3, **kwargs)
            out.append(env.rollout(120, _Replay(actions), break_when_any_done=False))
            env.close()
        return out

    def test_collector_batches_equal_serial_env(self):
        # a TorchRL collector resets finished sub-envs through step_and_maybe_reset ("_reset" masks)
        batches = []
        for mode in ("serial", "vector"):
            env = make_gym_env("Pendulum-v1", num_envs=3, batch_mode=mode, max_episode_steps=7, seed=1)
            torch.manual_seed(0)  # the collector's random actions
            collector = Collector(env, None, frames_per_batch=30, total_frames=60)
            batches.append([batch.clone() for batch in collector])
            collector.shutdown()
        for serial, vector in zip(*batches, strict=True):
            _assert_equal(serial, vector)
        assert [b["next", "done"].sum().item() for b in batches[0]] == [3, 3]

    def test_set_seed_follows_serial_env_chain(self):
        serial = SerialEnv(3, lambda: GymEnv("Pendulum-v1"))
        batch = GymBatchEnv("Pendulum-v1", 3)
        assert serial.set_seed(7) == batch.set_seed(7)
        _assert_equal(serial.reset(), batch.reset())
        serial.close()
        assert serial.set_seed(7, static_seed=True) == batch.set_seed(7, static_seed=True) == 7

    def test_partial_reset_keeps_other_observations(self):
        env = GymBatchEnv("Pendulum-v1", 3)
        env.set_seed(0)
        first = env.reset()["observation"]
        td = env.rand_step(env.reset())
        stepped = td["next", "observation"]
        reset = env.reset(td["next"].clone().set("_reset", torch.tensor([[False], [True], [False]])))
        assert torch.equal(reset["observation"][[0, 2]], stepped[[0, 2]])
        assert not torch.equal(reset["observation"][1], stepped[1])
        assert not torch.equal(first, stepped)

    def test_specs(self):
        env = TransformedEnv(GymBatchEnv("Pendulum-v1", 2))
        check_env_specs(env)
        assert env.batch_size == torch.Size([2])
        assert env.observation_spec["observation"].shape == torch.Size([2, 3])
        assert env.action_spec.shape == torch.Size([2, 1])

    @pytest.mark.parametrize("num_envs", [0, True, 2.0])
    def test_invalid_num_envs(self, num_envs):
        with pytest.raises(ValueError, match=rf"num_envs must be a positive int; got {num_envs!r}\."):
            GymBatchEnv("Pendulum-v1", num_envs)

    def test_refuses_spaces_it_does_not_step(self):
        with pytest.raises(
            ValueError, match=r"GymBatchEnv steps Box spaces only; CartPole-v1's action space is Discrete\(2\)"
        ):
            GymBatchEnv("CartPole-v1", 2)

    def test_reset_takes_no_keywords(self):
        with pytest.raises(TypeError, match=r"GymBatchEnv.reset takes no keyword arguments; got \['seed'\]\."):
            GymBatchEnv("Pendulum-v1", 2).reset(seed=0)
