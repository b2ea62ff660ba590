"""The cart-pole swing-up: a step against hand computations, saturation, reward, reset range, seeding, registration."""

from __future__ import annotations

import math
import subprocess
import sys

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from torchrl.envs import GymEnv, check_env_specs

from torchrl_multicalf.envs import CARTPOLE_SWING_UP_ID
from torchrl_multicalf.envs.cartpole_swing_up import (
    CartPoleSwingUpEnv,
    cartpole_swing_up_observation,
    cartpole_swing_up_reward,
    cartpole_swing_up_step,
)

PI = math.pi


def step(state, force):
    return cartpole_swing_up_step(np.array(state, dtype=np.float64), force)


class TestCartPoleSwingUpStep:
    def test_upright_pushed(self):
        # sin 0, cos 1, F = 10: temp = 100/11, theta_acc = -(100/11) / (0.5 (4/3 - 1/11)) = -600/41,
        # x_acc = 100/11 - 0.05 (-600/41) / 1.1 = 400/41
        new = step([0.0, 1.0, 0.0, 0.0], 10.0)
        assert new.tolist() == pytest.approx([0.02, 1.0 + 0.02 * 400 / 41, 0.0, -0.02 * 600 / 41], rel=1e-14)

    def test_horizontal_pole(self):
        # theta = pi/2 (sin 1, cos 0), theta_dot 2, F = 0.9: temp = (0.9 + 0.05 * 4) / 1.1 = 1,
        # theta_acc = 9.8 / (0.5 * 4/3) = 14.7, x_acc = temp = 1; every rate from the old state
        new = step([0.3, -0.5, PI / 2, 2.0], 0.9)
        assert new.tolist() == pytest.approx(
            [0.3 - 0.01, -0.5 + 0.02, PI / 2 + 0.04, 2.0 + 0.294], rel=1e-12, abs=1e-15
        )

    def test_force_clipped(self):
        state = [0.1, -0.2, 2.0, 0.5]
        assert np.array_equal(step(state, 11.0), step(state, 10.0))
        assert np.array_equal(step(state, -50.0), step(state, -10.0))
        assert not np.array_equal(step(state, 9.0), step(state, 10.0))

    def test_batch_is_elementwise(self):
        rng = np.random.default_rng(0)
        states = rng.uniform(-3.0, 3.0, size=(64, 4))
        forces = rng.uniform(-12.0, 12.0, size=64)
        batched = cartpole_swing_up_step(states, forces)
        assert all(np.array_equal(batched[i], cartpole_swing_up_step(states[i], forces[i])) for i in range(64))
        assert batched.dtype == np.float64


class TestSaturation:
    def test_track_end_stops_outward_motion(self):
        new = step([7.49, 1.0, 0.0, 0.0], 0.0)  # x would be 7.51
        assert new[0] == 7.5 and new[1] == 0.0
        new = step([-7.49, -1.0, 0.0, 0.0], 0.0)
        assert new[0] == -7.5 and new[1] == 0.0

    def test_track_end_keeps_inward_motion(self):
        new = step([7.51, -0.1, 0.0, 0.0], 0.0)  # x 7.508 is clipped, x_dot points back in and stays
        assert new[0] == 7.5 and new[1] == pytest.approx(-0.1)
        new = step([7.5, -1.0, 0.0, 0.0], 0.0)
        assert new[0] == pytest.approx(7.48) and new[1] == pytest.approx(-1.0)

    def test_inside_track_untouched(self):
        new = step([7.0, 1.0, 0.0, 0.0], 0.0)
        assert new[0] == pytest.approx(7.02) and new[1] == pytest.approx(1.0)

    def test_speed_limits(self):
        assert step([0.0, 11.99, 0.0, 0.0], 10.0)[1] == 12.0  # 11.99 + 0.195
        assert step([0.0, -11.99, 0.0, 0.0], -10.0)[1] == -12.0
        assert step([0.0, 0.0, PI / 2, 14.9], 0.0)[3] == 15.0  # 14.9 + 0.02 * 14.7 (+ the F = 0 term)
        assert step([0.0, 0.0, -PI / 2, -14.9], 0.0)[3] == -15.0

    def test_theta_not_wrapped(self):
        assert step([0.0, 0.0, 2 * PI - 0.01, 1.0], 0.0)[2] == pytest.approx(2 * PI + 0.01)


class TestReward:
    def test_upright_at_rest_is_zero(self):
        assert cartpole_swing_up_reward(np.zeros(4)) == 0.0
        assert cartpole_swing_up_reward(np.array([0.0, 0.0, 4 * PI, 0.0])) == pytest.approx(0.0, abs=1e-24)

    def test_terms(self):
        # -0.5 wrap(theta)^2 - 0.5 clip(x, -5, 5)^2 - 0.05 theta_dot^2 - 0.05 x_dot^2
        assert cartpole_swing_up_reward(np.array([1.0, 2.0, 0.0, 3.0])) == pytest.approx(-0.5 - 0.2 - 0.45)
        assert cartpole_swing_up_reward(np.array([0.0, 0.0, 1.5 * PI, 0.0])) == pytest.approx(-0.5 * (PI / 2) ** 2)
        assert cartpole_swing_up_reward(np.array([0.0, 0.0, -2.5 * PI, 0.0])) == pytest.approx(-0.5 * (PI / 2) ** 2)

    def test_hanging_is_the_largest_angle_cost(self):
        assert cartpole_swing_up_reward(np.array([0.0, 0.0, PI, 0.0])) == pytest.approx(-0.5 * PI**2)

    def test_position_cost_saturates(self):
        far = cartpole_swing_up_reward(np.array([[6.0, 0.0, 0.0, 0.0], [-7.5, 0.0, 0.0, 0.0]]))
        assert far.tolist() == [-12.5, -12.5]

    def test_env_rewards_the_state_reached(self):
        env = CartPoleSwingUpEnv()
        env.reset(seed=3)
        before = env.state.copy()
        _, reward, _, _, _ = env.step(np.array([4.0], dtype=np.float32))
        assert reward == float(cartpole_swing_up_reward(cartpole_swing_up_step(before, 4.0)))
        assert reward != float(cartpole_swing_up_reward(before))


class TestCartPoleSwingUpEnv:
    def test_registered(self):
        env = gym.make(CARTPOLE_SWING_UP_ID)
        assert env.spec.max_episode_steps == 1000
        assert isinstance(env.unwrapped, CartPoleSwingUpEnv)
        env.reset(seed=0)
        zero = np.zeros(1, dtype=np.float32)
        flags = [env.step(zero)[2:4] for _ in range(1000)]
        assert flags[-1] == (False, True)
        assert not any(terminated or truncated for terminated, truncated in flags[:-1])

    def test_registration_is_lazy(self):
        code = (
            "import sys, gymnasium, torchrl_multicalf; "
            "assert 'torchrl_multicalf/CartPoleSwingUp-v0' in gymnasium.registry; "
            "assert 'torchrl_multicalf.envs.cartpole_swing_up' not in sys.modules; "
            "assert 'stable_baselines3' not in sys.modules"
        )
        subprocess.run([sys.executable, "-c", code], check=True, timeout=120)

    def test_observation(self):
        env = CartPoleSwingUpEnv()
        obs, info = env.reset(seed=1)
        assert info == {} and obs.dtype == np.float32 and obs.shape == (5,)
        x, x_dot, theta, theta_dot = env.state
        expected = np.array([x, x_dot, math.cos(theta), math.sin(theta), theta_dot], dtype=np.float32)
        assert np.array_equal(obs, expected)
        assert np.array_equal(obs, cartpole_swing_up_observation(env.state))

    def test_reset_range(self):
        env = CartPoleSwingUpEnv()
        starts = []
        for seed in range(2000):
            env.reset(seed=seed)
            starts.append(env.state.copy())
        s = np.stack(starts)
        for i, (low, high) in enumerate([(-1.0, 1.0), (-1.0, 1.0), (0.0, 2 * PI), (-1.0, 1.0)]):
            assert s[:, i].min() >= low and s[:, i].max() <= high
            margin = 0.01 * (high - low)  # 2000 uniform draws: each end is approached within 1% (P(miss) ~ 4e-9)
            assert s[:, i].min() < low + margin and s[:, i].max() > high - margin

    def test_reset_draw(self):
        env = CartPoleSwingUpEnv()
        env.reset(seed=20260801)
        # as published: a float64 draw between float32 bounds, added to a float32 centre (float32 pi both times)
        half = np.array([1.0, 1.0, PI, 1.0], dtype=np.float32)
        draw = np.random.default_rng(20260801).uniform(-half, half)
        expected = np.array([0.0, 0.0, PI, 0.0], dtype=np.float32) + draw
        assert env.state.dtype == np.float64 and np.array_equal(env.state, expected)
        float64_pi = np.array([0.0, 0.0, PI, 0.0]) + draw
        assert not np.array_equal(env.state, float64_pi)  # the float32 pi is visible in the start state

    def test_a_float64_force_keeps_its_precision(self):
        env = CartPoleSwingUpEnv()
        env.reset(seed=0)
        start = env.state.copy()
        env.step(np.array([2.3], dtype=np.float64))
        assert np.array_equal(env.state, cartpole_swing_up_step(start, 2.3))
        env.state = start.copy()
        env.step(np.array([2.3], dtype=np.float32))  # a float32 force converts exactly
        assert np.array_equal(env.state, cartpole_swing_up_step(start, float(np.float32(2.3))))

    def test_seeding_reproducible(self):
        def episode(seed):
            env = gym.make(CARTPOLE_SWING_UP_ID)
            obs = [env.reset(seed=seed)[0]]
            for k in range(50):
                obs.append(env.step(np.array([np.sin(k)], dtype=np.float32))[0])
            return np.stack(obs)

        assert np.array_equal(episode(7), episode(7))
        assert not np.array_equal(episode(7)[0], episode(8)[0])

    def test_unseeded_reset_continues_the_stream(self):
        env = CartPoleSwingUpEnv()
        first = env.reset(seed=5)[0]
        second = env.reset()[0]
        again = CartPoleSwingUpEnv()
        assert np.array_equal(again.reset(seed=5)[0], first) and np.array_equal(again.reset()[0], second)
        assert not np.array_equal(first, second)

    @pytest.mark.filterwarnings("ignore:.*symmetric and normalized space")  # the force is in newtons, [-10, 10]
    def test_gymnasium_checker(self):
        check_env(CartPoleSwingUpEnv(), skip_render_check=True)

    def test_torchrl_specs(self):
        env = GymEnv(CARTPOLE_SWING_UP_ID)
        check_env_specs(env, seed=0)
        assert env.rollout(3)["next", "observation"].shape == (3, 5)

    def test_bad_action(self):
        env = CartPoleSwingUpEnv()
        env.reset(seed=0)
        with pytest.raises(ValueError, match=r"the action must hold one force; got shape \(2,\)"):
            env.step(np.zeros(2, dtype=np.float32))

    def test_no_rendering(self):
        with pytest.raises(ValueError, match="does not render; render_mode must be None; got 'human'"):
            CartPoleSwingUpEnv(render_mode="human")
