"""The TD3 builders: actor, Q-network, exploration noise and loss, checked against plain-torch references."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.data import Bounded
from torchrl.envs import ExplorationType, set_exploration_type
from torchrl.modules import MLP, AdditiveGaussianModule, TanhModule, ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss
from torchrl.objectives.value import TD0Estimator

from torchrl_multicalf.agents.td3 import (
    ACTIVATIONS,
    make_td3_actor,
    make_td3_exploration,
    make_td3_loss,
    make_td3_qvalue,
)

LOW, HIGH = [-1.0, 0.0], [1.0, 4.0]  # two action bounds that are not the trivial [-1, 1]
ACTIVATION_ERROR = r"^activation must be one of \['elu', 'relu', 'tanh'\]; got 'gelu'\.$"


def spec() -> Bounded:
    return Bounded(torch.tensor(LOW), torch.tensor(HIGH), shape=(2,))


def mlp_reference(layers: list[tuple[torch.Tensor, torch.Tensor]], x: torch.Tensor, act) -> torch.Tensor:
    """``x @ W.T + b`` layer after layer, ``act`` between them (none after the last)."""
    for i, (weight, bias) in enumerate(layers):
        x = x @ weight.T + bias
        if i < len(layers) - 1:
            x = act(x)
    return x


def actor_layers(actor) -> list[tuple[torch.Tensor, torch.Tensor]]:
    sd = actor.state_dict()
    return [(sd[f"module.0.module.{i}.weight"], sd[f"module.0.module.{i}.bias"]) for i in (0, 2, 4)]


def actor_reference(actor, obs: torch.Tensor, act=torch.relu) -> torch.Tensor:
    """The MLP, then ``low + (high - low) * (tanh + 1) / 2``."""
    low, high = torch.tensor(LOW), torch.tensor(HIGH)
    return low + (high - low) * (mlp_reference(actor_layers(actor), obs, act).tanh() + 1) / 2


def critic_layers(params, i: int) -> list[tuple[torch.Tensor, torch.Tensor]]:
    """Critic ``i`` of a loss's stacked ``[2, ...]`` Q-network parameters (hidden layer 0, output layer 2)."""
    return [(params["module", str(j), "weight"][i], params["module", str(j), "bias"][i]) for j in (0, 2)]


def fake_batch() -> TensorDict:
    g = torch.Generator().manual_seed(0)
    terminated = torch.tensor([[False], [True], [False], [False], [False]])
    return TensorDict(
        observation=torch.randn(5, 3, generator=g),
        action=torch.rand(5, 2, generator=g) * 4 - 1,  # some outside [LOW, HIGH] too: the data is what it is
        next=TensorDict(
            observation=torch.randn(5, 3, generator=g),
            reward=torch.randn(5, 1, generator=g),
            done=terminated.clone(),
            terminated=terminated,
            batch_size=[5],
        ),
        batch_size=[5],
    )


class TestActivations:
    def test_table(self):
        assert ACTIVATIONS == {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}

    @pytest.mark.parametrize("name", ["relu", "tanh", "elu"])
    def test_used_between_the_layers(self, name):
        actor = make_td3_actor(3, spec(), hidden_sizes=(4, 5), activation=name)
        q = make_td3_qvalue(3, 2, hidden_sizes=(4, 5), activation=name)
        for mlp in (actor[0].module, q.module):
            assert [type(m) for m in mlp] == [nn.Linear, ACTIVATIONS[name]] * 2 + [nn.Linear]

    def test_unknown_activation(self):
        with pytest.raises(ValueError, match=ACTIVATION_ERROR):
            make_td3_actor(3, spec(), activation="gelu")
        with pytest.raises(ValueError, match=ACTIVATION_ERROR):
            make_td3_qvalue(3, 2, activation="gelu")


class TestMakeTD3Actor:
    def test_structure_and_keys(self):
        actor = make_td3_actor(3, spec(), hidden_sizes=(4, 5))
        assert [type(m) for m in actor.module] == [type(actor[0]), TanhModule]
        assert isinstance(actor[0].module, MLP)
        assert actor[0].in_keys == ["observation"] and actor[0].out_keys == ["param"]
        assert actor[1].in_keys == ["param"] and actor[1].out_keys == ["action"]
        assert actor.in_keys == ["observation"] and actor.out_keys == ["param", "action"]
        shapes = {k: tuple(v.shape) for k, v in actor.state_dict().items()}
        assert shapes == {
            "module.0.module.0.weight": (4, 3),
            "module.0.module.0.bias": (4,),
            "module.0.module.2.weight": (5, 4),
            "module.0.module.2.bias": (5,),
            "module.0.module.4.weight": (2, 5),
            "module.0.module.4.bias": (2,),
            "module.1.action_low": (2,),
            "module.1.action_high": (2,),
        }
        assert actor[1].action_low.tolist() == LOW and actor[1].action_high.tolist() == HIGH

    def test_default_widths(self):
        actor = make_td3_actor(3, spec())
        linears = [(m.in_features, m.out_features) for m in actor[0].module if isinstance(m, nn.Linear)]
        assert linears == [(3, 256), (256, 256), (256, 2)]
        assert [type(m) for m in actor[0].module] == [nn.Linear, nn.ReLU] * 2 + [nn.Linear]

    def test_custom_keys(self):
        actor = make_td3_actor(3, spec(), hidden_sizes=(4,), observation_key="obs", action_key="act")
        assert actor.in_keys == ["obs"] and actor.out_keys == ["param", "act"]
        out = actor(TensorDict(obs=torch.zeros(2, 3), batch_size=[2]))
        assert set(out.keys()) == {"obs", "param", "act"}

    def test_output_is_the_squashed_mlp(self):
        torch.manual_seed(0)
        actor = make_td3_actor(3, spec(), hidden_sizes=(4, 5))
        obs = torch.randn(7, 3)
        out = actor(TensorDict(observation=obs, batch_size=[7]))
        assert out["action"].shape == (7, 2) and out["param"].shape == (7, 2)
        torch.testing.assert_close(out["param"], mlp_reference(actor_layers(actor), obs, torch.relu))
        torch.testing.assert_close(out["action"], actor_reference(actor, obs))

    def test_actions_stay_in_the_bounds(self):
        torch.manual_seed(1)
        actor = make_td3_actor(3, spec(), hidden_sizes=(4,))
        action = actor(TensorDict(observation=100 * torch.randn(200, 3), batch_size=[200]))["action"]
        low, high = torch.tensor(LOW), torch.tensor(HIGH)
        assert bool(((action >= low) & (action <= high)).all())

    def test_saturated_output_is_exactly_the_bounds(self):
        actor = make_td3_actor(3, spec(), hidden_sizes=(4,))
        last = actor[0].module[2]
        with torch.no_grad():
            last.weight.zero_()
            last.bias.copy_(torch.tensor([50.0, -50.0]))  # tanh = +1 on the first action, -1 on the second
        action = actor(TensorDict(observation=torch.randn(3, 3), batch_size=[3]))["action"]
        assert action.tolist() == [[HIGH[0], LOW[1]]] * 3

    def test_unbatched_input(self):
        actor = make_td3_actor(3, spec(), hidden_sizes=(4,))
        assert actor(TensorDict(observation=torch.zeros(3)))["action"].shape == (2,)

    def test_wrong_observation_size(self):
        actor = make_td3_actor(3, spec(), hidden_sizes=(4,))
        with pytest.raises(RuntimeError, match=r"mat1 and mat2 shapes cannot be multiplied \(2x4 and 3x4\)"):
            actor(TensorDict(observation=torch.zeros(2, 4), batch_size=[2]))


class TestMakeTD3QValue:
    def test_structure_and_keys(self):
        q = make_td3_qvalue(3, 2, hidden_sizes=(4,))
        assert isinstance(q, ValueOperator) and isinstance(q.module, MLP)
        assert q.in_keys == ["action", "observation"] and q.out_keys == ["state_action_value"]
        assert {k: tuple(v.shape) for k, v in q.state_dict().items()} == {
            "module.0.weight": (4, 5),  # obs_dim + action_dim inputs
            "module.0.bias": (4,),
            "module.2.weight": (1, 4),
            "module.2.bias": (1,),
        }

    def test_default_widths(self):
        q = make_td3_qvalue(3, 2)
        assert [(m.in_features, m.out_features) for m in q.module if isinstance(m, nn.Linear)] == [
            (5, 256),
            (256, 256),
            (256, 1),
        ]

    def test_custom_keys(self):
        q = make_td3_qvalue(3, 2, hidden_sizes=(4,), observation_key="obs", action_key="act")
        assert q.in_keys == ["act", "obs"]

    def test_custom_action_key_still_writes_state_action_value(self):
        q = make_td3_qvalue(3, 2, hidden_sizes=(4,), action_key="act")
        assert q.out_keys == ["state_action_value"]

    def test_value_reads_action_then_observation(self):
        torch.manual_seed(0)
        q = make_td3_qvalue(3, 2, hidden_sizes=(4,))
        obs, action = torch.randn(6, 3), torch.randn(6, 2)
        out = q(TensorDict(observation=obs, action=action, batch_size=[6]))["state_action_value"]
        sd = q.state_dict()
        layers = [(sd["module.0.weight"], sd["module.0.bias"]), (sd["module.2.weight"], sd["module.2.bias"])]
        assert out.shape == (6, 1)
        # the MLP's input is cat([action, observation]): the order of in_keys
        torch.testing.assert_close(out, mlp_reference(layers, torch.cat([action, obs], -1), torch.relu))


class TestMakeTD3Exploration:
    def test_structure(self):
        actor = make_td3_actor(3, spec(), hidden_sizes=(4,))
        explore = make_td3_exploration(actor, spec(), sigma=0.3)
        assert len(explore) == 2 and explore[0] is actor
        noise = explore[1]
        assert isinstance(noise, AdditiveGaussianModule)
        assert noise.in_keys == ["action"] and noise.out_keys == ["action"]
        assert explore.in_keys == ["observation"] and explore.out_keys == ["param", "action"]
        assert (noise.mean.item(), noise.std.item(), noise.sigma.item()) == (0.0, torch.tensor(0.3).item(), 1.0)
        assert make_td3_exploration(actor, spec())[1].std.item() == torch.tensor(0.1).item()  # the default sigma

    def test_no_annealing(self):
        noise = make_td3_exploration(make_td3_actor(3, spec(), hidden_sizes=(4,)), spec(), sigma=0.3)[1]
        noise.step(10_000)
        assert noise.sigma.item() == 1.0  # sigma_init = sigma_end = 1: the std stays sigma

    @pytest.mark.parametrize("kind", [ExplorationType.DETERMINISTIC, ExplorationType.MODE, ExplorationType.MEAN])
    def test_inactive_outside_random(self, kind):
        torch.manual_seed(0)
        actor = make_td3_actor(3, spec(), hidden_sizes=(4,))
        explore = make_td3_exploration(actor, spec(), sigma=0.3)
        obs = torch.randn(8, 3)
        with set_exploration_type(kind):
            noisy = explore(TensorDict(observation=obs, batch_size=[8]))["action"]
        assert torch.equal(noisy, actor(TensorDict(observation=obs, batch_size=[8]))["action"])

    def test_random_adds_clipped_gaussian_noise(self):
        torch.manual_seed(0)
        actor = make_td3_actor(3, spec(), hidden_sizes=(4,))
        explore = make_td3_exploration(actor, spec(), sigma=0.3)
        obs = torch.randn(64, 3)
        clean = actor(TensorDict(observation=obs, batch_size=[64]))["action"]
        torch.manual_seed(5)
        with set_exploration_type(ExplorationType.RANDOM):
            noisy = explore(TensorDict(observation=obs, batch_size=[64]))["action"]
        torch.manual_seed(5)
        noise = torch.normal(torch.zeros(64, 2), torch.full((64, 2), 0.3))
        expected = torch.minimum(torch.maximum(clean + noise, torch.tensor(LOW)), torch.tensor(HIGH))
        torch.testing.assert_close(noisy, expected, rtol=0, atol=0)
        assert not torch.equal(noisy, clean)

    def test_noise_is_clipped_to_the_bounds(self):
        actor = make_td3_actor(3, spec(), hidden_sizes=(4,))
        with torch.no_grad():
            actor[0].module[2].weight.zero_()
            actor[0].module[2].bias.copy_(torch.tensor([50.0, -50.0]))  # the actor sits on [HIGH[0], LOW[1]]
        explore = make_td3_exploration(actor, spec(), sigma=0.5)
        torch.manual_seed(0)
        with set_exploration_type(ExplorationType.RANDOM):
            noisy = explore(TensorDict(observation=torch.zeros(400, 3), batch_size=[400]))["action"]
        assert noisy[:, 0].max().item() == HIGH[0] and noisy[:, 1].min().item() == LOW[1]
        # about half of the draws push outside and are clipped onto the bound, the rest move inside
        assert 150 < int((noisy[:, 0] == HIGH[0]).sum()) < 250 and 150 < int((noisy[:, 1] == LOW[1]).sum()) < 250


def build_loss(**kw):
    torch.manual_seed(0)
    actor = make_td3_actor(3, spec(), hidden_sizes=(4, 5))
    qvalue = make_td3_qvalue(3, 2, hidden_sizes=(4,))
    loss, updater = make_td3_loss(actor, qvalue, spec(), **kw)
    return actor, qvalue, loss, updater


class TestMakeTD3Loss:
    def test_settings(self):
        _, _, loss, updater = build_loss()
        assert isinstance(loss, TD3Loss) and isinstance(updater, SoftUpdate)
        assert (loss.num_qvalue_nets, loss.loss_function, loss.policy_noise, loss.noise_clip) == (2, "l2", 0.2, 0.5)
        assert loss.delay_actor is True and loss.delay_qvalue is True and loss.deactivate_vmap is True
        assert isinstance(loss.value_estimator, TD0Estimator)
        assert loss.value_estimator.gamma.item() == torch.tensor(0.99).item()
        assert updater.eps == 0.995
        assert loss.min_action.tolist() == LOW and loss.max_action.tolist() == HIGH

    def test_custom_settings(self):
        _, _, loss, updater = build_loss(
            gamma=0.5, loss_function="l1", policy_noise=0.3, noise_clip=0.1, polyak=0.75, deactivate_vmap=False
        )
        assert (loss.loss_function, loss.policy_noise, loss.noise_clip, loss.deactivate_vmap) == ("l1", 0.3, 0.1, False)
        assert loss.value_estimator.gamma.item() == 0.5 and updater.eps == 0.75

    @pytest.mark.parametrize("name", ["l2", "l1", "smooth_l1"])
    def test_each_loss_function_trains(self, name):
        _, _, loss, _ = build_loss(loss_function=name)
        assert loss.loss_function == name
        loss.value_loss(fake_batch())[0].backward()  # TorchRL's distance_loss knows it

    def test_unknown_loss_function_is_refused_before_the_first_update(self):
        with pytest.raises(ValueError) as info:
            build_loss(loss_function="huber")  # TorchRL's NotImplementedError came only at the first update
        assert str(info.value) == "make_td3_loss: loss_function must be one of 'l2', 'l1', 'smooth_l1'; got 'huber'."

    def test_parameters(self):
        actor, _, loss, _ = build_loss()
        params, target = loss.qvalue_network_params, loss.target_qvalue_network_params
        assert params.batch_size == (2,)
        assert {k: tuple(v.shape) for k, v in params.flatten_keys(".").items()} == {
            "module.0.weight": (2, 4, 5),
            "module.0.bias": (2, 4),
            "module.2.weight": (2, 1, 4),
            "module.2.bias": (2, 1),
        }
        w = params["module", "0", "weight"]
        assert not torch.equal(w[0], w[1])  # two critics, initialised apart
        # the targets start as the critics and the actor's; the loss trains the actor's own parameters
        assert all(torch.equal(target[k], params[k]) for k in params.keys(True, True))
        actor_target = loss.target_actor_network_params
        assert all(
            torch.equal(actor_target[k], loss.actor_network_params[k])
            for k in loss.actor_network_params.keys(True, True)
        )
        assert loss.actor_network_params["module", "0", "module", "0", "weight"] is actor[0].module[0].weight

    def test_loss_values_against_a_reference(self):
        # policy_noise above noise_clip: the clip is exercised; gamma 0.9 and one terminated sample
        actor, _, loss, _ = build_loss(gamma=0.9, policy_noise=1.0, noise_clip=0.3)
        batch = fake_batch()
        torch.manual_seed(3)
        out = loss(batch.clone())
        torch.manual_seed(3)
        noise = (torch.randn(5, 2) * 1.0).clamp(-0.3, 0.3)  # TD3's target smoothing, drawn first

        params = loss.qvalue_network_params.detach()
        target = loss.target_qvalue_network_params

        def q(layers, obs, action):
            return mlp_reference(layers, torch.cat([action, obs], -1), torch.relu).squeeze(-1)

        obs, action, nxt = batch["observation"], batch["action"], batch["next"]
        next_action = torch.minimum(
            torch.maximum(actor_reference(actor, nxt["observation"]) + noise, torch.tensor(LOW)),
            torch.tensor(HIGH),
        )
        next_value = torch.minimum(*(q(critic_layers(target, i), nxt["observation"], next_action) for i in range(2)))
        target_value = nxt["reward"].squeeze(-1) + 0.9 * (~nxt["terminated"].squeeze(-1)) * next_value
        pred = torch.stack([q(critic_layers(params, i), obs, action) for i in range(2)])
        loss_qvalue = ((pred - target_value) ** 2).sum(0).mean()
        loss_actor = -q(critic_layers(params, 0), obs, actor_reference(actor, obs)).mean()  # the first critic

        tol = {"rtol": 1e-5, "atol": 1e-6}
        torch.testing.assert_close(out["target_value"], target_value, **tol)
        torch.testing.assert_close(out["next_state_value"], next_value, **tol)
        torch.testing.assert_close(out["pred_value"], pred, **tol)
        torch.testing.assert_close(out["loss_qvalue"], loss_qvalue, **tol)
        torch.testing.assert_close(out["loss_actor"], loss_actor, **tol)
        assert out["target_value"][1].item() == pytest.approx(nxt["reward"][1].item())  # terminated: no bootstrap

    def test_one_backward(self):
        actor, _, loss, _ = build_loss()
        out = loss(fake_batch())
        (out["loss_actor"] + out["loss_qvalue"]).backward()
        for name, p in actor.named_parameters():
            assert p.grad is not None and bool(p.grad.isfinite().all()) and bool(p.grad.ne(0).any()), name
        for key, p in loss.qvalue_network_params.items(True, True):
            assert p.grad is not None and bool(p.grad.isfinite().all()) and bool(p.grad.ne(0).any()), key
        for key, p in loss.target_qvalue_network_params.items(True, True):
            assert p.grad is None, key

    def test_actor_loss_does_not_train_the_critics_nor_the_critic_loss_the_actor(self):
        actor, _, loss, _ = build_loss()
        loss(fake_batch())["loss_actor"].backward()
        assert all(p.grad is None for p in loss.qvalue_network_params.values(True, True))
        assert all(p.grad is not None for p in actor.parameters())
        actor.zero_grad(set_to_none=True)
        loss(fake_batch())["loss_qvalue"].backward()
        assert all(p.grad is None for p in actor.parameters())
        assert all(p.grad is not None for p in loss.qvalue_network_params.values(True, True))

    def test_soft_update_moves_targets_by_one_minus_polyak(self):
        _, _, loss, updater = build_loss(polyak=0.75)
        before = loss.target_qvalue_network_params.clone()
        actor_before = loss.target_actor_network_params.clone()
        with torch.no_grad():
            loss.qvalue_network_params.apply_(lambda p: p.add_(1.0))
            loss.actor_network_params.apply_(lambda p: p.add_(2.0))
        updater.step()
        for key, value in before.items(True, True):
            torch.testing.assert_close(loss.target_qvalue_network_params[key], value + 0.25, rtol=0, atol=1e-6)
        for key, value in actor_before.items(True, True):
            expected = value + 0.5 if key[-1] in ("weight", "bias") else value  # the action bounds are no parameters
            torch.testing.assert_close(loss.target_actor_network_params[key], expected, rtol=0, atol=1e-6)
