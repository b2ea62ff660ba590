import math

import pytest
import torch
from tensordict import TensorDict
from torch import nn
from torchrl.modules import MLP, Actor, ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss

from torchrl_multicalf.objectives import LagrangeMultiplier, TD3LagrangianLoss


def tanh_actor(bias: float = 0.0) -> Actor:
    """a = tanh(0 * s + bias)."""
    layer = nn.Linear(1, 1)
    nn.init.zeros_(layer.weight)
    nn.init.constant_(layer.bias, bias)
    return Actor(nn.Sequential(layer, nn.Tanh()), in_keys=["observation"])


def linear_q(w_obs: float, w_act: float, bias: float, *, out_key: str = "state_action_value") -> ValueOperator:
    """Q(s, a) = w_obs s + w_act a + bias (MLP concatenates observation and action)."""
    mlp = MLP(in_features=2, out_features=1, num_cells=[])
    with torch.no_grad():
        mlp[0].weight.copy_(torch.tensor([[w_obs, w_act]]))
        mlp[0].bias.fill_(bias)
    return ValueOperator(mlp, in_keys=["observation", "action"], out_keys=[out_key])


def make_loss(*, cost_logit=(0.0, 0.0, 0.0), multiplier=None, **kwargs) -> TD3LagrangianLoss:
    kwargs.setdefault("bounds", (-1.0, 1.0))
    loss = TD3LagrangianLoss(
        tanh_actor(),
        linear_q(0.0, 0.0, 0.0),
        linear_q(*cost_logit, out_key="cost_logit"),
        multiplier=multiplier,
        **kwargs,
    )
    loss.make_value_estimator(gamma=0.5)
    return loss


def transitions(done, cost, *, terminated=None, reward=None, is_init=None) -> TensorDict:
    n = len(done)
    done = torch.tensor(done).reshape(n, 1)

    def column(values, default):
        return default if values is None else torch.tensor(values).reshape(n, 1)

    return TensorDict(
        observation=torch.zeros(n, 1),
        action=torch.zeros(n, 1),
        is_init=column(is_init, torch.zeros(n, 1, dtype=torch.bool)),
        next=TensorDict(
            observation=torch.zeros(n, 1),
            reward=column(reward, torch.zeros(n, 1)),
            done=done,
            terminated=column(terminated, done.clone()),
            cost=column(cost, None),
            batch_size=[n],
        ),
        batch_size=[n],
    )


class TestTD3LagrangianLoss:
    def test_is_a_td3_loss(self):
        loss = make_loss()
        assert isinstance(loss, TD3Loss)
        assert ("next", "cost") in loss.in_keys
        assert {"loss_cost_qvalue", "cost_target_value", "lagrange_multiplier"} <= set(loss.out_keys)

    def test_cost_target_does_not_bootstrap_at_done(self):
        # Q_C' = sigmoid(0) = 0.5 everywhere: the target is c where done (terminated or truncated), else c + 0.5
        loss = make_loss()
        SoftUpdate(loss, tau=0.5)
        batch = transitions(
            [True, True, False, True],
            [1.0, 0.0, 0.0, 1.0],  # terminated outside, truncated inside, running, truncated outside
            terminated=[True, False, False, False],
        )
        loss_cost, metadata = loss.cost_value_loss(batch)
        assert metadata["cost_target_value"].tolist() == [1.0, 0.0, 0.5, 1.0]
        # BCE at p = 0.5 is ln 2 whatever the target
        assert loss_cost.item() == pytest.approx(math.log(2.0), abs=1e-7)
        assert metadata["pred_cost_value"].tolist() == [0.5, 0.5, 0.5, 0.5]

    def test_cost_target_reads_the_target_network(self):
        loss = make_loss()
        updater = SoftUpdate(loss, tau=0.5)
        batch = transitions([False], [0.0])
        with torch.no_grad():
            loss.cost_qvalue_network_params["module", "0", "bias"].fill_(math.log(3.0))  # sigmoid: 0.75
        assert loss.cost_value_loss(batch)[1]["cost_target_value"].tolist() == [0.5]  # the target is unchanged
        updater.step()  # the target logit is now ln(3) / 2: sigmoid = 1 / (1 + 3 ** -0.5)
        target = loss.cost_value_loss(batch)[1]["cost_target_value"]
        assert target.tolist() == pytest.approx([1 / (1 + 3**-0.5)], abs=1e-7)

    def test_soft_update_covers_the_cost_critic(self):
        loss = make_loss()
        updater = SoftUpdate(loss, tau=0.25)
        with torch.no_grad():
            loss.cost_qvalue_network_params["module", "0", "bias"].fill_(1.0)
        updater.step()
        assert loss.target_cost_qvalue_network_params["module", "0", "bias"].item() == 0.25

    def test_reward_scale(self):
        # Q_R = 0 and every step terminated: the reward critics' target is reward_scale * r
        loss = make_loss(reward_scale=0.5)
        SoftUpdate(loss, tau=0.5)
        batch = transitions([True, True], [0.0, 0.0], reward=[2.0, -1.0])
        _, metadata = loss.value_loss(batch)
        assert metadata["target_value"].tolist() == [1.0, -0.5]
        assert batch["next", "reward"].flatten().tolist() == [2.0, -1.0]  # the batch is not scaled in place

    def test_actor_loss_adds_the_weighted_cost(self):
        # Q_R = 0, Q_C = sigmoid(4 a), a = tanh(b) = 0, lambda = 2: loss = -0 + 2 * 0.5;
        # d loss / d b = 2 * sigmoid'(0) * 4 * tanh'(0) = 2
        loss = make_loss(cost_logit=(0.0, 4.0, 0.0), multiplier=LagrangeMultiplier(initial=2.0))
        batch = transitions([True], [0.0])
        loss_actor, metadata = loss.actor_loss(batch)
        assert loss_actor.item() == 1.0
        assert metadata["state_action_cost_actor"].tolist() == [0.5]
        loss_actor.backward()
        assert loss.actor_network_params["module", "0", "bias"].grad.item() == 2.0
        assert all(p.grad is None for p in loss.cost_qvalue_network_params.values(True, True))

    def test_zero_multiplier_is_td3(self):
        loss = make_loss(cost_logit=(0.0, 4.0, 0.0))
        batch = transitions([True], [0.0])
        lagrangian, _ = loss.actor_loss(batch)
        plain, _ = TD3Loss.actor_loss(loss, batch)
        assert torch.equal(lagrangian, plain)

    def test_forward(self):
        loss = make_loss(multiplier=LagrangeMultiplier(initial=0.5))
        SoftUpdate(loss, tau=0.5)
        out = loss(transitions([True, False], [1.0, 0.0]))
        assert sorted(k for k in out.keys() if k.startswith("loss_")) == [
            "loss_actor",
            "loss_cost_qvalue",
            "loss_qvalue",
        ]
        assert out["lagrange_multiplier"].item() == 0.5
        assert out["cost_target_value"].tolist() == [1.0, 0.5]

    def test_parameters_and_state_dict(self):
        loss = make_loss()
        ids = {id(p) for p in loss.parameters()}
        assert all(id(p) in ids for p in loss.cost_qvalue_network_params.values(True, True))
        keys = loss.state_dict().keys()
        assert "multiplier.value" in keys
        assert any(k.startswith("target_cost_qvalue_network_params") for k in keys)


class TestInitialObservationFIFO:
    def test_keeps_the_last_fifo_size_starts(self):
        loss = make_loss(fifo_size=3)
        batch = transitions([False] * 6, [0.0] * 6, is_init=[True, False, True, True, False, True])
        batch["observation"] = torch.arange(6.0).unsqueeze(-1)
        assert loss.record_initial_observations(batch) == 3  # of 4 starts, the last 3
        assert sorted(loss.initial_observations[:]["observation"].flatten().tolist()) == [2.0, 3.0, 5.0]
        batch = transitions([False], [0.0], is_init=[True])
        batch["observation"] = torch.full((1, 1), 10.0)
        assert loss.record_initial_observations(batch) == 1
        assert sorted(loss.initial_observations[:]["observation"].flatten().tolist()) == [3.0, 5.0, 10.0]

    def test_time_order_of_a_collector_batch(self):
        # a [2 envs, 3 steps] batch: starts at (env 0, t 2), (env 1, t 0), (env 1, t 1); the latest two in time
        loss = make_loss(fifo_size=2)
        flat = transitions([False] * 6, [0.0] * 6, is_init=[False, False, True, True, True, False])
        flat["observation"] = torch.tensor([0.0, 1.0, 2.0, 10.0, 11.0, 12.0]).unsqueeze(-1)
        assert loss.record_initial_observations(flat.reshape(2, 3)) == 2
        assert sorted(loss.initial_observations[:]["observation"].flatten().tolist()) == [2.0, 11.0]

    def test_update_multiplier_from_the_estimate(self):
        loss = make_loss()  # Q_C = sigmoid(0) = 0.5 on the initial observations
        loss.record_initial_observations(transitions([False], [0.0], is_init=[True]))
        assert loss.initial_cost_estimate().item() == 0.5
        assert loss.update_multiplier() == pytest.approx(0.045, abs=1e-8)  # 0.1 * (0.5 - 0.05)

    def test_no_start_in_the_batch(self):
        loss = make_loss()
        assert loss.record_initial_observations(transitions([False], [0.0])) == 0
        with pytest.raises(RuntimeError, match="no initial observations recorded yet"):
            loss.update_multiplier()

    def test_needs_init_tracker(self):
        with pytest.raises(KeyError, match=r"no 'is_init' entry: add InitTracker\(\)"):
            make_loss().record_initial_observations(transitions([False], [0.0]).exclude("is_init"))


class TestArguments:
    def test_bad_arguments(self):
        with pytest.raises(TypeError, match="cost_qvalue_network must be a TensorDictModule"):
            TD3LagrangianLoss(tanh_actor(), linear_q(0, 0, 0), nn.Linear(2, 1), bounds=(-1.0, 1.0))
        with pytest.raises(ValueError, match=r"not the cost logit key 'cost_logit'"):
            TD3LagrangianLoss(tanh_actor(), linear_q(0, 0, 0), linear_q(0, 0, 0), bounds=(-1.0, 1.0))
        with pytest.raises(ValueError, match="reward_scale must be a positive finite float; got 0"):
            make_loss(reward_scale=0)
        with pytest.raises(ValueError, match=r"fifo_size must be a positive int \(episodes\); got 0"):
            make_loss(fifo_size=0)
        with pytest.raises(TypeError, match="multiplier must be a LagrangeMultiplier or None; got int"):
            make_loss(multiplier=1)

    def test_missing_cost(self):
        with pytest.raises(KeyError, match=r"reads \('next', 'cost'\), which the batch does not hold"):
            make_loss().cost_value_loss(transitions([True], [0.0]).exclude(("next", "cost")))


@pytest.mark.usefixtures("one_thread")
def test_learns_to_satisfy_the_constraint():
    """A bandit whose unconstrained optimum violates the constraint: lambda rises until the actor satisfies it.

    One-step episodes from s = 1: reward a, cost 1 when a > 0.5, exploration noise 0.2, the published rates
    (rewards x 0.01 for the reward critics, multiplier step 0.1, FIFO of 20 initial observations, one multiplier
    update every 5 critic steps). The reward drives the actor up until the cost critic's estimate on the initial
    observations exceeds the budget; lambda rises and the actor falls back inside the goal. The critics' last
    layers start at Q_R = 0 and Q_C = sigmoid(-4) (a random start moves the actor first by the critics' noise).
    Six seeds behaved alike (peak estimate 0.4-0.76, lambda's peak 0.13-0.39, last-10 estimate at most 0.023).
    """
    torch.manual_seed(0)
    lin = nn.Linear(1, 1)
    nn.init.zeros_(lin.weight)
    nn.init.zeros_(lin.bias)
    actor = Actor(nn.Sequential(lin, nn.Tanh()), in_keys=["observation"])
    qvalue = ValueOperator(MLP(in_features=2, out_features=1, num_cells=[16]), in_keys=["observation", "action"])
    cost_qvalue = ValueOperator(
        MLP(in_features=2, out_features=1, num_cells=[16]), in_keys=["observation", "action"], out_keys=["cost_logit"]
    )
    for net, bias in ((qvalue, 0.0), (cost_qvalue, -4.0)):
        nn.init.zeros_(net.module[-1].weight)
        nn.init.constant_(net.module[-1].bias, bias)
    loss = TD3LagrangianLoss(actor, qvalue, cost_qvalue, bounds=(-1.0, 1.0), reward_scale=0.01, loss_function="l2")
    loss.make_value_estimator(gamma=0.99)
    updater = SoftUpdate(loss, tau=0.05)
    actor_optim = torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), lr=0.02)
    critics = [
        *loss.qvalue_network_params.flatten_keys().values(),
        *loss.cost_qvalue_network_params.flatten_keys().values(),
    ]
    critic_optim = torch.optim.Adam(critics, lr=0.01)
    n, obs = 128, torch.ones(128, 1)
    actions, estimates, lambdas = [], [], []
    for step in range(200):
        with torch.no_grad():
            a = (actor(TensorDict(observation=obs, batch_size=[n]))["action"] + 0.2 * torch.randn(n, 1)).clamp(-1, 1)
        done = torch.ones(n, 1, dtype=torch.bool)
        batch = TensorDict(
            observation=obs,
            action=a,
            is_init=done.clone(),
            batch_size=[n],
            next=TensorDict(
                observation=obs,
                reward=a.clone(),
                cost=(a > 0.5).float(),
                done=done,
                terminated=done.clone(),
                batch_size=[n],
            ),
        )
        critic_optim.zero_grad()
        (loss.value_loss(batch)[0] + loss.cost_value_loss(batch)[0]).backward()
        critic_optim.step()
        if step % 2 == 0:
            actor_optim.zero_grad()
            loss.actor_loss(batch)[0].backward()
            actor_optim.step()
            updater.step()
        if step % 5 == 0:
            loss.record_initial_observations(batch)
            estimates.append(loss.initial_cost_estimate().item())
            lambdas.append(loss.update_multiplier())
            with torch.no_grad():
                actions.append(actor(TensorDict(observation=obs[:1], batch_size=[1]))["action"].item())
    assert max(actions) > 0.35  # the reward drove the actor towards the boundary
    assert max(estimates) > 0.15  # where the cost critic saw the constraint violated
    assert max(lambdas) > 0.1  # the multiplier rose
    assert sum(estimates[-10:]) / 10 < 0.05  # until the estimate met the budget
    assert actions[-1] < 0.5  # and the deterministic actor ends its episodes inside the goal
