"""TwinQValue: reductions, construction from a trained TD3Loss, validation."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_multicalf.agents import make_td3_actor, make_td3_loss, make_td3_qvalue
from torchrl_multicalf.modules import TwinQValue
from torchrl_multicalf.testing import LinearValue

Q_KEYS = ["action", "observation"]


def twin():
    return [
        LinearValue([1.0, 1.0, 0.0], in_keys=Q_KEYS, out_key="q"),
        LinearValue([3.0, 0.0, 1.0], in_keys=Q_KEYS, out_key="q"),
    ]


def data():
    # q1 = a + o0 = 3, q2 = 3a + o1 = 7
    return TensorDict(action=torch.tensor([[1.0]]), observation=torch.tensor([[2.0, 4.0]]), batch_size=[1])


class TestTwinQValue:
    @pytest.mark.parametrize("reduce, expected", [("min", 3.0), ("mean", 5.0), ("max", 7.0)])
    def test_reduce(self, reduce, expected):
        out = TwinQValue(twin(), reduce=reduce)(data())
        assert out["state_action_value"].tolist() == [[expected]]

    def test_default_is_min(self):
        # the authors' research code used max; the TD3 convention (clipped double-Q) is min: q1 = 3, q2 = 7
        out = TwinQValue(twin())(data())
        assert out["state_action_value"].tolist() == [[3.0]]

    def test_default_from_td3_loss_is_min(self):
        spec = Bounded(-1.0, 1.0, shape=(1,))
        torch.manual_seed(0)
        loss, _ = make_td3_loss(
            make_td3_actor(2, spec, hidden_sizes=(4,)), make_td3_qvalue(2, 1, hidden_sizes=(4,)), spec
        )
        with torch.no_grad():  # critic 1 = critic 0 + 1 on every parameter: different values
            loss.qvalue_network_params.apply_(lambda p: p.add_(torch.arange(2.0).reshape(2, *[1] * (p.dim() - 1))))
        value = TwinQValue.from_td3_loss(loss)
        td = data()
        per_critic = [net(td.clone())["state_action_value"] for net in value.qvalue_networks]
        assert not torch.equal(*per_critic)
        assert torch.equal(value(td.clone())["state_action_value"], torch.minimum(*per_critic))

    def test_from_td3_loss_reads_trained_copies(self):
        spec = Bounded(-1.0, 1.0, shape=(1,))
        torch.manual_seed(0)
        qvalue = make_td3_qvalue(2, 1, hidden_sizes=(4,))
        loss, _ = make_td3_loss(make_td3_actor(2, spec, hidden_sizes=(4,)), qvalue, spec)
        with torch.no_grad():  # "train": change the loss's copies only
            loss.qvalue_network_params.apply_(lambda p: p.add_(torch.arange(2.0).reshape(2, *[1] * (p.dim() - 1))))
        value = TwinQValue.from_td3_loss(loss, reduce="max")
        td = data()
        manual = []
        for i in range(2):
            with loss.qvalue_network_params[i].to_module(loss.qvalue_network):
                manual.append(loss.qvalue_network(td.clone())["state_action_value"])
        assert torch.allclose(value(td.clone())["state_action_value"], torch.maximum(*manual))
        original = qvalue(td.clone())["state_action_value"]
        assert not torch.allclose(value(td.clone())["state_action_value"], original)

    def test_from_td3_loss_is_a_snapshot(self):
        spec = Bounded(-1.0, 1.0, shape=(1,))
        loss, _ = make_td3_loss(
            make_td3_actor(2, spec, hidden_sizes=(4,)), make_td3_qvalue(2, 1, hidden_sizes=(4,)), spec
        )
        value = TwinQValue.from_td3_loss(loss)
        before = value(data())["state_action_value"].clone()
        with torch.no_grad():
            loss.qvalue_network_params.apply_(lambda p: p.add_(1.0))
        assert torch.equal(value(data())["state_action_value"], before)

    def test_invalid_reduce(self):
        with pytest.raises(ValueError, match=r"reduce must be one of \('min', 'mean', 'max'\); got 'sum'"):
            TwinQValue(twin(), reduce="sum")

    def test_mismatched_in_keys(self):
        with pytest.raises(ValueError, match="all critics must read the same in_keys"):
            TwinQValue([twin()[0], LinearValue([1.0, 1.0])])

    def test_empty(self):
        with pytest.raises(ValueError, match="at least one critic"):
            TwinQValue([])


class TestLiveFromTD3Loss:
    """A live value follows the loss's optimiser steps; the default copy does not."""

    def test_follows_optimiser_steps(self):
        torch.manual_seed(0)
        spec = Bounded(-1.0, 1.0, shape=(1,))
        loss, _ = make_td3_loss(
            make_td3_actor(3, spec, hidden_sizes=(8,)), make_td3_qvalue(3, 1, hidden_sizes=(8,)), spec
        )
        live, frozen = TwinQValue.from_td3_loss(loss, live=True), TwinQValue.from_td3_loss(loss)
        td = TensorDict(observation=torch.randn(4, 3), action=torch.rand(4, 1), batch_size=[4])
        before = frozen(td.clone())["state_action_value"]
        torch.testing.assert_close(live(td.clone())["state_action_value"], before, rtol=0, atol=0)
        opt = torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), lr=0.1)
        nxt = TensorDict(
            observation=torch.randn(16, 3),
            reward=torch.randn(16, 1),
            done=torch.zeros(16, 1, dtype=torch.bool),
            terminated=torch.zeros(16, 1, dtype=torch.bool),
        )
        batch = TensorDict(observation=torch.randn(16, 3), action=torch.rand(16, 1) * 2 - 1, next=nxt, batch_size=[16])
        loss.value_loss(batch)[0].backward()
        opt.step()
        after = TwinQValue.from_td3_loss(loss)(td.clone())["state_action_value"]
        assert not torch.equal(after, before)
        torch.testing.assert_close(live(td.clone())["state_action_value"], after, rtol=0, atol=0)
        torch.testing.assert_close(frozen(td.clone())["state_action_value"], before, rtol=0, atol=0)
