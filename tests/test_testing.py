"""The mock env and mock modules used across tests, doctests and tutorials."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import check_env_specs

from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv


class TestMockEnv:
    def test_specs(self):
        check_env_specs(MockEnv([2, 3]))
        check_env_specs(MockEnv(4))

    def test_episode_lengths(self):
        ro = MockEnv([2, 5, 3]).rollout(10, break_when_any_done=False)
        ends = ro["next", "done"].squeeze(-1)
        assert ends.sum(-1).tolist() == [5, 2, 3]

    def test_dynamics(self):
        ro = MockEnv(5).rollout(3, ConstantActor([0.5]))
        assert ro["next", "observation"].tolist() == [[1.0, 0.5], [2.0, 1.0], [3.0, 1.5]]
        assert ro["next", "reward"].flatten().tolist() == [0.5, 0.5, 0.5]

    def test_bad_lengths(self):
        with pytest.raises(ValueError, match="episode_lengths must be positive ints"):
            MockEnv([3, 0])


class TestConstantActor:
    def test_fresh_tensor(self):
        actor = ConstantActor([1.0])
        a = actor(TensorDict(observation=torch.zeros(2, 2), batch_size=[2]))["action"]
        a.add_(1.0)
        b = actor(TensorDict(observation=torch.zeros(2, 2), batch_size=[2]))["action"]
        assert b.flatten().tolist() == [1.0, 1.0]


class TestLinearValue:
    def test_q_function(self):
        q = LinearValue([1.0, 0.0, 2.0], in_keys=["observation", "action"], out_key="q")
        td = TensorDict(observation=torch.tensor([1.0, 5.0]), action=torch.tensor([3.0]))
        assert q(td)["q"].tolist() == [7.0]
