import pytest
import torch

from torchrl_multicalf.objectives.functional import cost_critic_target, lagrangian_advantage, multiplier_step


class TestMultiplierStep:
    def test_ascent_by_hand(self):
        # 0.25 + 0.5 * (0.75 - 0.25) = 0.5 (dyadic: exact in float32)
        out = multiplier_step(torch.tensor(0.25), torch.tensor(0.75), 0.25, lr=0.5, lambda_max=10.0)
        assert out.item() == 0.5

    def test_projection_at_both_bounds(self):
        low = multiplier_step(torch.tensor(0.125), torch.tensor(0.0), 0.5, lr=0.5, lambda_max=1.0)
        high = multiplier_step(torch.tensor(0.75), torch.tensor(1.0), 0.0, lr=0.5, lambda_max=1.0)
        assert (low.item(), high.item()) == (0.0, 1.0)

    def test_elementwise(self):
        out = multiplier_step(torch.tensor([0.0, 1.0]), torch.tensor([1.0, 0.0]), 0.5, lr=1.0, lambda_max=2.0)
        assert out.tolist() == [0.5, 0.5]


class TestLagrangianAdvantage:
    def test_by_hand(self):
        # (A_R - 3 A_C) / 4
        out = lagrangian_advantage(torch.tensor([4.0, -2.0, 1.0]), torch.tensor([0.0, 2.0, -1.0]), torch.tensor(3.0))
        assert out.tolist() == [1.0, -2.0, 1.0]

    def test_zero_multiplier_is_the_reward_advantage(self):
        a_r = torch.tensor([[0.3], [-1.7]])
        assert torch.equal(lagrangian_advantage(a_r, torch.ones(2, 1), 0.0), a_r)

    def test_mismatched_shapes(self):
        with pytest.raises(ValueError, match=r"reward_advantage \[3, 1\], cost_advantage \[3\]"):
            lagrangian_advantage(torch.zeros(3, 1), torch.zeros(3), 1.0)

    def test_non_scalar_multiplier(self):
        with pytest.raises(ValueError, match=r"multiplier must be a scalar; got shape \[2\]"):
            lagrangian_advantage(torch.zeros(2), torch.zeros(2), torch.ones(2))


class TestCostCriticTarget:
    def test_no_bootstrap_at_any_episode_end(self):
        cost = torch.tensor([[1.0], [0.0], [0.0], [1.0], [0.0]])
        # terminated outside, terminated inside, running, truncated outside, truncated inside
        done = torch.tensor([[True], [True], [False], [True], [True]])
        out = cost_critic_target(cost, done, torch.full((5, 1), 0.25))
        assert out.flatten().tolist() == [1.0, 0.0, 0.25, 1.0, 0.0]

    def test_a_probability(self):
        # a per-step cost of 1 before the end would push c + Q' above 1: the target stays a probability
        out = cost_critic_target(torch.ones(1, 1), torch.zeros(1, 1, dtype=torch.bool), torch.full((1, 1), 0.5))
        assert out.item() == 1.0

    def test_done_must_be_bool(self):
        with pytest.raises(TypeError, match="done must be a bool tensor; got torch.float32"):
            cost_critic_target(torch.zeros(2, 1), torch.zeros(2, 1), torch.zeros(2, 1))

    def test_mismatched_shapes(self):
        with pytest.raises(ValueError, match=r"expected tensors of one shape; got cost \[2, 1\], done \[2\]"):
            cost_critic_target(torch.zeros(2, 1), torch.zeros(2, dtype=torch.bool), torch.zeros(2, 1))
