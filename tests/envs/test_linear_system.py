"""LinearSystemEnv and double_integrator: dynamics, reward, goal distance, noise, seeding, resets, validation."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import check_env_specs

from torchrl_multicalf.controllers.lqr import LQRController
from torchrl_multicalf.envs.linear_system import LinearSystemEnv, double_integrator


def test_double_integrator():
    # zero-order hold of p'' = u: p += dt v + dt^2/2 u, v += dt u
    A, B = double_integrator(0.2)
    assert A.dtype == B.dtype == torch.float64
    assert A.tolist() == [[1.0, 0.2], [0.0, 1.0]]
    assert B.flatten().tolist() == pytest.approx([0.02, 0.2], rel=1e-15)


def one_step(env: LinearSystemEnv, x, u) -> TensorDict:
    td = TensorDict(observation=torch.tensor([x]), action=torch.tensor([u]), batch_size=[1])
    return env.step(td)["next"]


class TestLinearSystemEnv:
    @pytest.mark.parametrize("batch_size", [[], [3], [2, 2]])
    def test_specs(self, batch_size):
        check_env_specs(LinearSystemEnv(batch_size=batch_size))

    def test_hand_derived_step(self):
        # x = (1, 2), u = 20 clipped to u_max = 10, dt = 0.1, no noise:
        # x' = (1 + 0.1 * 2 + 0.005 * 10, 2 + 0.1 * 10) = (1.25, 3); reward = -(1 + 4 + 0.1 * 10**2) = -15;
        # goal distance = |(1.25, 3)| - 0.1 = 3.25 - 0.1
        env = LinearSystemEnv(batch_size=[1], w_max=0.0, u_max=10.0, r=0.1, goal_radius=0.1)
        nxt = one_step(env, [1.0, 2.0], [20.0])
        assert nxt["observation"].tolist() == [[pytest.approx(1.25, rel=1e-6), pytest.approx(3.0, rel=1e-6)]]
        assert nxt["reward"].tolist() == [[-15.0]]
        assert nxt["goal_distance"].tolist() == [[pytest.approx(3.15, rel=1e-6)]]
        assert nxt["done"].tolist() == nxt["terminated"].tolist() == [[False]]

    def test_goal_distance_is_zero_inside_the_goal(self):
        env = LinearSystemEnv(goal_radius=0.5)
        x = torch.tensor([[0.3, 0.4], [0.0, 0.0], [3.0, 4.0]])
        assert env.goal_distance(x).flatten().tolist() == [0.0, 0.0, 4.5]

    def test_dynamics_without_noise(self):
        env = LinearSystemEnv(batch_size=[2], w_max=0.0)
        env.set_seed(1)
        ro = env.rollout(2, LQRController(torch.zeros(1, 2)))  # u = 0: free motion
        x = ro["observation"][:, 0]
        assert torch.equal(ro["next", "observation"][:, 0], x @ env.A.T)
        assert torch.equal(ro["next", "reward"][:, 0], -(x * x).sum(-1, keepdim=True))
        # the next step starts where the last one ended
        assert torch.equal(ro["observation"][:, 1], ro["next", "observation"][:, 0])

    def test_noise_is_bounded_and_present(self):
        env = LinearSystemEnv(batch_size=[256], w_max=0.002)
        env.set_seed(0)
        ro = env.rollout(1, LQRController(torch.zeros(1, 2)))
        w = ro["next", "observation"][:, 0] - ro["observation"][:, 0] @ env.A.T
        assert float(w.abs().max()) <= 0.002 + 1e-6
        assert float(w.abs().max()) > 0.0019  # 512 uniform draws: the largest is within 0.1% of the bound

    def test_initial_states_fill_the_box(self):
        env = LinearSystemEnv(batch_size=[512], x0_max=0.5)
        env.set_seed(0)
        x0 = env.reset()["observation"]
        assert float(x0.abs().max()) <= 0.5
        assert float(x0.min()) < -0.49 and float(x0.max()) > 0.49

    def test_seeding(self):
        # initial states and noise come from the env's own generator
        env, zero = LinearSystemEnv(batch_size=[3]), LQRController(torch.zeros(1, 2))
        env.set_seed(7)
        first = env.rollout(4, zero)["observation"]
        env.set_seed(7)
        assert torch.equal(env.rollout(4, zero)["observation"], first)
        env.set_seed(8)
        assert not torch.equal(env.rollout(4, zero)["observation"], first)

    def test_partial_reset_keeps_other_envs(self):
        env = LinearSystemEnv(batch_size=[2])
        env.set_seed(0)
        td = env.reset()
        td2 = env.reset(td.clone().set("_reset", torch.tensor([[True], [False]])))
        assert torch.equal(td2["observation"][1], td["observation"][1])
        assert not torch.equal(td2["observation"][0], td["observation"][0])
        assert torch.equal(td2["goal_distance"], env.goal_distance(td2["observation"]))

    def test_custom_system(self):
        # a scalar system x' = 0.5 x + 2 u, no noise: x = 4, u = 1 -> 4
        env = LinearSystemEnv(torch.tensor([[0.5]]), torch.tensor([[2.0]]), batch_size=[1], w_max=0.0, r=1.0)
        nxt = one_step(env, [4.0], [1.0])
        assert nxt["observation"].tolist() == [[4.0]]
        assert nxt["reward"].tolist() == [[-17.0]]  # -(16 + 1)
        assert env.action_spec.shape == (1, 1)

    def test_invalid_goal_radius(self):
        with pytest.raises(ValueError, match="goal_radius must be positive; got 0.0"):
            LinearSystemEnv(goal_radius=0.0)

    @pytest.mark.parametrize("name", ["w_max", "x0_max", "u_max", "r"])
    def test_negative_bounds(self, name):
        with pytest.raises(ValueError, match=rf"{name} must be >= 0; got -1.0"):
            LinearSystemEnv(**{name: -1.0})

    def test_nan_bound(self):
        with pytest.raises(ValueError, match="w_max must be >= 0; got nan"):
            LinearSystemEnv(w_max=math.nan)

    def test_mismatched_matrices(self):
        with pytest.raises(ValueError, match=r"A must be \[n, n\] and B \[n, m\]; got \(2, 2\) and \(3, 1\)"):
            LinearSystemEnv(torch.eye(2), torch.ones(3, 1))
        with pytest.raises(ValueError, match=r"got \(2, 3\) and \(2, 1\)"):
            LinearSystemEnv(torch.ones(2, 3), torch.ones(2, 1))


class TestMakeLinearSystemEnv:
    @pytest.mark.parametrize("num_envs", [1, 3])
    def test_specs_and_transforms(self, num_envs):
        from torchrl_multicalf.envs.linear_system import make_linear_system_env

        env = make_linear_system_env(num_envs=num_envs, max_episode_steps=7, seed=0, u_max=4.0)
        check_env_specs(env)
        assert env.batch_size == (() if num_envs == 1 else (num_envs,))
        ro = env.rollout(7)
        assert ro["next", "truncated"][..., -1, 0].all() and ro["is_init"][..., 0, 0].all()
        torch.testing.assert_close(ro["next", "episode_reward"][..., -1, :], ro["next", "reward"].sum(-2))
        assert env.action_spec.high.flatten().tolist() == [4.0] * max(num_envs, 1)

    def test_bad_num_envs(self):
        from torchrl_multicalf.envs.linear_system import make_linear_system_env

        with pytest.raises(ValueError, match="num_envs must be a positive int; got 0"):
            make_linear_system_env(num_envs=0)
