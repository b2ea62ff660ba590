import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.modules import ProbabilisticActor, ValueOperator
from torchrl.objectives import ClipPPOLoss

from torchrl_multicalf.objectives import LagrangeMultiplier, PPOLagrangianLoss


def constant_value(value: float, *, out_key: str = "state_value") -> ValueOperator:
    """V(s) = value, with a weight that can still learn."""
    layer = nn.Linear(1, 1)
    nn.init.zeros_(layer.weight)
    nn.init.constant_(layer.bias, value)
    return ValueOperator(layer, in_keys=["observation"], out_keys=[out_key])


def gaussian_actor(loc: float = 0.0, log_scale: float = 0.0) -> ProbabilisticActor:
    """a ~ Normal(w s + loc, exp(log_scale)): no squashing, so a stored sample's log-prob is recomputed exactly."""
    layer = nn.Linear(1, 1)
    nn.init.zeros_(layer.weight)
    nn.init.constant_(layer.bias, loc)
    net = nn.Sequential(layer, AddStateIndependentNormalScale(1, init_value=log_scale))
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=["observation"], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        distribution_class=torch.distributions.Normal,
        return_log_prob=True,
        default_interaction_type="random",
    )


def make_loss(*, multiplier=None, **kwargs) -> PPOLagrangianLoss:
    kwargs.setdefault("entropy_coeff", 0.0)
    kwargs.setdefault("loss_critic_type", "l2")
    loss = PPOLagrangianLoss(
        gaussian_actor(),
        constant_value(0.0),
        constant_value(0.5, out_key="cost_state_value"),
        multiplier=multiplier,
        **kwargs,
    )
    loss.make_value_estimator(gamma=1.0, lmbda=1.0)
    return loss


def trajectory(done, cost, *, terminated=None, reward=None) -> TensorDict:
    """A batch of len(done) steps in time order, observation 0."""
    n = len(done)
    done = torch.tensor(done).reshape(n, 1)
    return TensorDict(
        observation=torch.zeros(n, 1),
        action=torch.zeros(n, 1),
        action_log_prob=torch.zeros(n),
        next=TensorDict(
            observation=torch.zeros(n, 1),
            reward=torch.zeros(n, 1) if reward is None else torch.tensor(reward).reshape(n, 1),
            done=done,
            terminated=done.clone() if terminated is None else torch.tensor(terminated).reshape(n, 1),
            cost=torch.tensor(cost).reshape(n, 1),
            batch_size=[n],
        ),
        batch_size=[n],
    )


class TestPPOLagrangianLoss:
    def test_is_a_clip_ppo_loss(self):
        loss = make_loss()
        assert isinstance(loss, ClipPPOLoss)
        assert loss.out_keys[-2:] == ["loss_cost_critic", "lagrange_multiplier"]
        assert ("next", "cost") in loss.in_keys

    def test_combined_advantage_by_hand(self):
        # lambda = 1: A = (A_R - A_C) / 2; at ratio 1 (fresh policy) ClipPPOLoss's objective is -mean(A)
        loss = make_loss(multiplier=LagrangeMultiplier(initial=1.0))
        with torch.no_grad():
            batch = loss.actor_network(TensorDict(observation=torch.zeros(4, 1), batch_size=[4]))
        batch["advantage"] = torch.tensor([[1.0], [-2.0], [0.5], [3.0]])
        batch["cost_advantage"] = torch.tensor([[0.0], [1.0], [-1.0], [1.0]])
        batch["value_target"] = torch.zeros(4, 1)
        batch["cost_value_target"] = torch.full((4, 1), 0.5)
        out = loss(batch)
        # A = [0.5, -1.5, 0.75, 1.0], mean 0.1875
        assert out["loss_objective"].item() == -0.1875
        assert out["lagrange_multiplier"].item() == 1.0
        assert out["mean_ratio"].item() == 1.0
        # the caller's batch keeps the reward advantage
        assert batch["advantage"].flatten().tolist() == [1.0, -2.0, 0.5, 3.0]

    def test_zero_multiplier_is_clip_ppo(self):
        loss = make_loss()
        ppo = ClipPPOLoss(loss.actor_network, loss.critic_network, entropy_coeff=0.0, loss_critic_type="l2")
        with torch.no_grad():
            batch = loss.actor_network(TensorDict(observation=torch.zeros(4, 1), batch_size=[4]))
        batch["advantage"] = torch.tensor([[1.0], [-2.0], [0.5], [3.0]])
        batch["cost_advantage"] = torch.ones(4, 1)
        batch["value_target"] = torch.ones(4, 1)
        batch["cost_value_target"] = torch.zeros(4, 1)
        out, ref = loss(batch), ppo(batch)
        for key in ("loss_objective", "loss_critic", "clip_fraction"):
            assert torch.equal(out[key], ref[key]), key

    def test_cost_gae_does_not_bootstrap_at_truncation(self):
        # gamma_C = 1, lambda_C = 1, V_C = 0.5: targets are the costs to the episode's end, and a truncated step
        # (done, not terminated) adds no V_C(s') = 0.5 although the reward GAE would bootstrap there
        loss = make_loss(cost_lmbda=1.0)
        batch = trajectory(
            [False, False, True, False, True], [0.0, 0.0, 1.0, 0.0, 0.0], terminated=[False, False, False, False, True]
        )
        with torch.no_grad():
            loss.cost_value_estimator(batch)
        assert batch["cost_value_target"].flatten().tolist() == [1.0, 1.0, 1.0, 0.0, 0.0]
        assert batch["cost_advantage"].flatten().tolist() == [0.5, 0.5, 0.5, -0.5, -0.5]

    def test_cost_gae_lambda(self):
        # lambda_C = 0.5, V_C = 0.5: deltas [0, 0, 0.5], A_C = [0.125, 0.25, 0.5]
        loss = make_loss(cost_lmbda=0.5)
        batch = trajectory([False, False, True], [0.0, 0.0, 1.0])
        with torch.no_grad():
            loss.cost_value_estimator(batch)
        assert batch["cost_advantage"].flatten().tolist() == [0.125, 0.25, 0.5]

    def test_cost_critic_loss_by_hand(self):
        # l2, V_C = 0.5, targets [1, 1, 1, 0, 0]: mean (0.25) times cost_critic_coeff 2
        loss = make_loss(cost_lmbda=1.0, cost_critic_coeff=2.0)
        batch = trajectory([False, False, True, False, True], [0.0, 0.0, 1.0, 0.0, 0.0])
        with torch.no_grad():
            batch = loss.actor_network(batch)
        out = loss(batch)  # both advantages computed inside, as ClipPPOLoss does
        assert out["loss_cost_critic"].item() == 0.5
        out["loss_cost_critic"].backward()
        assert loss.cost_critic_network.module.bias.grad.item() != 0.0

    def test_cost_critic_coeff_defaults_to_critic_coeff(self):
        assert make_loss(critic_coeff=0.25).cost_critic_coeff == 0.25
        assert make_loss().cost_critic_coeff == 1.0

    def test_parameters_include_the_cost_head(self):
        loss = make_loss()
        ids = {id(p) for p in loss.parameters()}
        assert all(id(p) in ids for p in loss.cost_critic_network.parameters())
        assert "multiplier.value" in loss.state_dict()

    def test_update_multiplier_from_finished_episodes(self):
        # two episodes end (costs 1 and 0): mean 0.5; the cost on the running step is not an episode's
        loss = make_loss()
        batch = trajectory([False, True, False, True, False], [1.0, 1.0, 0.0, 0.0, 1.0])
        assert loss.episode_cost(batch).item() == 0.5
        assert loss.update_multiplier(batch) == pytest.approx(0.045, abs=1e-8)  # 0.1 * (0.5 - 0.05)

    def test_no_finished_episode_leaves_the_multiplier(self):
        loss = make_loss(multiplier=LagrangeMultiplier(initial=0.5))
        batch = trajectory([False, False], [1.0, 1.0])
        assert loss.episode_cost(batch) is None
        assert loss.update_multiplier(batch) == 0.5

    def test_episode_cost_key(self):
        loss = make_loss()
        loss.set_keys(episode_cost="episode_cost")  # e.g. RewardSum over a per-step cost
        batch = trajectory([True, True], [0.0, 0.0])
        batch["next", "episode_cost"] = torch.tensor([[3.0], [1.0]])
        assert loss.episode_cost(batch).item() == 2.0

    def test_set_keys_reach_the_cost_estimator(self):
        loss = make_loss(cost_lmbda=1.0)
        loss.set_keys(cost="violation", cost_advantage="a_c")
        batch = trajectory([True], [0.0])
        batch["next", "violation"] = torch.ones(1, 1)
        with torch.no_grad():
            loss.cost_value_estimator(batch)
        assert batch["a_c"].item() == 0.5
        assert ("next", "violation") in loss.in_keys

    def test_missing_entries(self):
        loss = make_loss()
        with pytest.raises(KeyError, match=r"the batch holds no \('next', 'cost'\) entry"):
            loss.episode_cost(trajectory([True], [0.0]).exclude(("next", "cost")))
        with pytest.raises(KeyError, match="run loss.cost_value_estimator"):
            loss.loss_cost_critic(trajectory([True], [0.0]))

    def test_bad_arguments(self):
        with pytest.raises(TypeError, match="cost_critic_network must be a TensorDictModule"):
            PPOLagrangianLoss(gaussian_actor(), constant_value(0.0), nn.Linear(1, 1))
        with pytest.raises(ValueError, match=r"writes \['state_value'\], not the cost value key 'cost_state_value'"):
            PPOLagrangianLoss(gaussian_actor(), constant_value(0.0), constant_value(0.0))
        with pytest.raises(ValueError, match=r"cost_lmbda must be a float in \[0, 1\]"):
            make_loss(cost_lmbda=1.5)
        with pytest.raises(ValueError, match="cost_critic_coeff must be a finite float >= 0 or None; got -1"):
            make_loss(cost_critic_coeff=-1)
        with pytest.raises(TypeError, match="multiplier must be a LagrangeMultiplier or None; got float"):
            make_loss(multiplier=0.5)


def bandit_batch(actor, n: int) -> TensorDict:
    """One-step episodes: reward a (more is better), cost 1 when a > 0.5 (the episode ends outside the goal)."""
    with torch.no_grad():
        batch = actor(TensorDict(observation=torch.ones(n, 1), batch_size=[n]))
    a = batch["action"]
    done = torch.ones(n, 1, dtype=torch.bool)
    batch["next"] = TensorDict(
        observation=torch.ones(n, 1),
        reward=a.clone(),
        cost=(a > 0.5).float(),
        done=done,
        terminated=done.clone(),
        batch_size=[n],
    )
    return batch


@pytest.mark.usefixtures("one_thread")
def test_learns_to_satisfy_the_constraint():
    """A bandit whose unconstrained optimum violates the constraint: lambda rises until the policy satisfies it.

    The reward a grows without bound, the cost is a > 0.5, the budget P(a > 0.5) <= 0.05. The policy starts at
    a ~ N(0, 0.37^2) (10% violations) and the reward drives it across the constraint; lambda rises and the policy
    falls back inside, then creeps up again towards the boundary as lambda decays. The multiplier's step is 0.5
    (the published 0.1 is too slow for 60 batches: the policy then runs to a violation rate of 1, where every
    cost is 1 and the cost advantage carries no signal). Three seeds gave last-10-batch violation rates of
    1.6-1.7%.
    """
    torch.manual_seed(0)
    actor = gaussian_actor(loc=0.0, log_scale=-1.0)
    loss = PPOLagrangianLoss(
        actor,
        constant_value(0.0),
        constant_value(0.0, out_key="cost_state_value"),
        multiplier=LagrangeMultiplier(lr=0.5),
        entropy_coeff=0.0,
        loss_critic_type="l2",
    )
    loss.make_value_estimator(gamma=1.0, lmbda=1.0)
    optim = torch.optim.Adam(loss.parameters(), lr=0.01)
    lambdas, violations = [], []
    for _ in range(60):
        batch = bandit_batch(actor, 256)
        violations.append(batch["next", "cost"].mean().item())
        lambdas.append(loss.update_multiplier(batch))
        with torch.no_grad():
            loss.cost_value_estimator(loss.value_estimator(batch))
        for _ in range(4):
            out = loss(batch)
            total = sum(v for k, v in out.items() if k.startswith("loss_"))
            optim.zero_grad()
            total.backward()
            optim.step()
    assert max(violations[:15]) > 0.3  # the reward drove the policy across the constraint
    assert max(lambdas) > 1.0  # the multiplier rose
    assert sum(violations[-10:]) / 10 < 0.05  # until the policy satisfied the budget
    loc = actor(TensorDict(observation=torch.ones(1, 1), batch_size=[1]))["loc"].item()
    assert 0.2 < loc < 0.5  # and it still seeks reward, inside the goal
