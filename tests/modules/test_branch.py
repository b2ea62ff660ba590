"""TensorDictBranch: each branch reads only its own keys, and an actor that misses the action key is named."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_multicalf import MultiCALFModule, TwinQValue
from torchrl_multicalf.agents import make_td3_qvalue
from torchrl_multicalf.modules.branch import TensorDictBranch
from torchrl_multicalf.testing import ConstantActor, LinearValue


def test_branch_returns_its_action_and_value_and_reads_only_its_keys():
    branch = TensorDictBranch(
        "base", ConstantActor([2.0]), LinearValue([0.0, 0.0, 1.0], in_keys=["observation", "action"])
    )
    td = TensorDict(observation=torch.ones(3, 2), action=torch.full((3, 1), -5.0), other=torch.zeros(3), batch_size=[3])
    action, value = branch(td)
    assert action.flatten().tolist() == [2.0, 2.0, 2.0]
    assert value.flatten().tolist() == [2.0, 2.0, 2.0]  # the critic saw the branch's own action, not the input's
    assert td["action"].flatten().tolist() == [-5.0, -5.0, -5.0]  # and the input is untouched
    assert branch.in_keys == ["observation"]


def test_an_actor_writing_another_key_is_named_before_a_q_critic_runs():
    torch.manual_seed(0)
    q = TwinQValue([make_td3_qvalue(2, 1, hidden_sizes=(4,)), make_td3_qvalue(2, 1, hidden_sizes=(4,))])
    wrong = TensorDictModule(lambda obs: obs[..., :1], in_keys=["observation"], out_keys=["other_action"])
    policy = MultiCALFModule(wrong, q, ConstantActor([-1.0]), LinearValue([0.0, 0.0]), seed=0)
    td = TensorDict(
        observation=torch.ones(2, 2),
        is_init=torch.ones(2, 1, dtype=torch.bool),
        multicalf=policy.rule.zero_state(torch.Size([2])),
        batch_size=[2],
    )
    with pytest.raises(
        KeyError, match=r"base_actor \(TensorDictModule\) did not write the action key 'action'.*other_action"
    ):
        policy(td)


def test_a_critic_missing_its_value_key_is_named():
    critic = TensorDictModule(lambda obs: obs.sum(-1, keepdim=True), in_keys=["observation"], out_keys=["v"])
    branch = TensorDictBranch("alt", ConstantActor([1.0]), critic)
    branch.value_key = "missing"
    with pytest.raises(KeyError, match="alt_value .* did not write its value key 'missing'"):
        branch(TensorDict(observation=torch.ones(2, 2), batch_size=[2]))
