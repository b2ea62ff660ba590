import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

from torchrl_multicalf.envs import AUV_ID, make_gym_env
from torchrl_multicalf.envs.contaminated_zone_auv import ContaminatedZoneAUVEnv, auv_in_zone


def at(x, y, theta=math.pi / 2, v_x=0.0, v_y=0.0, omega=0.0) -> ContaminatedZoneAUVEnv:
    env = ContaminatedZoneAUVEnv()
    env.reset(seed=0)
    env.x, env.y, env.theta, env.v_x, env.v_y, env.omega = x, y, theta, v_x, v_y, omega
    return env


class TestContaminatedZoneAUVEnv:
    def test_registered(self):
        env = gym.make(AUV_ID)
        assert env.spec.max_episode_steps == 1500 and isinstance(env.unwrapped, ContaminatedZoneAUVEnv)
        check_env(env.unwrapped, skip_render_check=True)

    def test_reset_draws_in_the_published_order(self):
        obs, _ = ContaminatedZoneAUVEnv().reset(seed=7)
        rng = np.random.RandomState(7)
        x, y, theta = rng.uniform(-1.25, 1.25), rng.uniform(0, 4 / 3), rng.uniform(0.45 * math.pi, 0.55 * math.pi)
        v = [rng.uniform(-0.2, 0.2) for _ in range(3)]
        expected = np.array([x, y, math.cos(theta), math.sin(theta), *v], dtype=np.float32)
        assert np.array_equal(obs, expected)

    def test_published_dtypes_after_a_step(self):
        # NumPy 2's promotion: 0.2 * float32 F_lat makes omega and then theta float32; the rest stays float64
        env = ContaminatedZoneAUVEnv()
        env.reset(seed=3)
        env.step(np.array([0.3, 0.1], dtype=np.float32))
        assert (type(env.theta), type(env.omega)) == (np.float32, np.float32)
        assert {type(env.x), type(env.y), type(env.v_x), type(env.v_y)} == {np.float64}

    def test_one_step_by_hand(self):
        # pointing up at rest at (0, 1): thrust (0, 0.5), weight -0.5 -> no force; no drag below 1e-6; no torque
        env = at(0.0, 1.0)
        _, reward, terminated, truncated, info = env.step(np.array([0.5, 0.0], dtype=np.float32))
        assert env.omega == 0.0 and abs(env.v_x) < 1e-17 and abs(env.v_y) < 1e-16 and abs(env.y - 1.0) < 1e-17
        # reward: -0.25 * 9 - 0.25 * 0 - 5 (x = 0, (y - 2)^2 / 0.36 = 2.78 > 1: outside the zone) = -2.25
        assert reward == -2.25 and not terminated and not truncated and info == {"frozen": False}

    def test_zone_is_left_of_a_parabola(self):
        # x / 0.81 (not x^2): far left is inside at y = 2, the mirror image is not
        assert auv_in_zone(np.array([-2.4, 2.4, 0.0]), np.array([2.0, 2.0, 2.5])).tolist() == [True, False, True]
        env = at(-2.0, 2.0)
        _, reward, *_ = env.step(np.zeros(2, dtype=np.float32))
        # sinking for one step (v_y = -0.01): y = 2 - 0.0002
        assert env.y == pytest.approx(1.9998, abs=1e-12) and env.v_y == pytest.approx(-0.01, abs=1e-12)
        expected = -0.25 * (env.y - 4) ** 2 - 0.25 * env.x**2 - 0.05 * env.v_x**2 - 0.05 * env.v_y**2 - 5
        assert reward == np.float32(expected)

    def test_freezes_in_the_hole(self):
        env = at(0.1, 3.999, v_y=1.0)
        env.step(np.zeros(2, dtype=np.float32))
        assert env.frozen and (env.v_x, env.v_y, env.omega) == (0.0, 0.0, 0.0)
        x, y = env.x, env.y
        _, reward, *_ = env.step(np.array([1.0, 0.5], dtype=np.float32))  # frozen: nothing moves, reward accrues
        assert (env.x, env.y) == (x, y) and reward == np.float32(-0.25 * (y - 4) ** 2 - 0.25 * x**2)

    def test_ceiling_beside_the_hole(self):
        # outside the hole the surface is a wall: y is clipped to 4.01 and the upward velocity zeroed
        env = at(1.0, 3.995, v_y=1.0)
        env.step(np.zeros(2, dtype=np.float32))
        assert not env.frozen and env.y == 4.01 and env.v_y == 0.0

    def test_side_wall(self):
        env = at(2.5, 1.0, v_x=1.0)
        env.step(np.zeros(2, dtype=np.float32))
        assert env.x == 2.51 and env.v_x == 0.0

    def test_action_is_clipped(self):
        a, b = at(0.0, 1.0), at(0.0, 1.0)
        a.step(np.array([5.0, -3.0], dtype=np.float32))
        b.step(np.array([1.0, -0.5], dtype=np.float32))
        assert (a.x, a.y, a.theta, a.v_x, a.v_y, a.omega) == (b.x, b.y, b.theta, b.v_x, b.v_y, b.omega)

    def test_in_goal(self):
        obs = np.zeros((3, 7), dtype=np.float32)
        obs[:, :2] = [[0.4, 4.0], [0.41, 4.01], [0.0, 3.99]]
        assert ContaminatedZoneAUVEnv.in_goal(obs).tolist() == [True, False, False]

    def test_wrong_action_shape(self):
        with pytest.raises(ValueError, match=r"two thrusts \(F_long, F_lat\); got shape \(3,\)"):
            at(0.0, 1.0).step(np.zeros(3, dtype=np.float32))

    def test_render_mode_refused(self):
        with pytest.raises(ValueError, match="render_mode must be None; got 'human'"):
            ContaminatedZoneAUVEnv(render_mode="human")  # type: ignore[arg-type]

    def test_torchrl_specs(self):
        check_env_specs(make_gym_env(AUV_ID, num_envs=2, seed=0))
