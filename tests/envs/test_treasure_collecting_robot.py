import math

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from torchrl.envs.utils import check_env_specs

from torchrl_multicalf.envs import ROBOT_ID, make_gym_env
from torchrl_multicalf.envs.treasure_collecting_robot import TreasureCollectingRobotEnv, wrap_angle


def robot(seed: int = 0) -> TreasureCollectingRobotEnv:
    env = TreasureCollectingRobotEnv()
    env.reset(seed=seed)
    return env


class TestTreasureCollectingRobotEnv:
    def test_registered(self):
        env = gym.make(ROBOT_ID)
        assert env.spec.max_episode_steps == 1000 and isinstance(env.unwrapped, TreasureCollectingRobotEnv)
        check_env(env.unwrapped, skip_render_check=True)

    def test_reset(self):
        obs, info = TreasureCollectingRobotEnv().reset(seed=20260801)
        rng = np.random.default_rng(20260801)
        start = np.array([rng.uniform(0.7, 0.9), rng.uniform(0.1, 0.9)], dtype=np.float32)
        assert np.array_equal(obs[:2], start) and obs[2:6].tolist() == [-1.0, np.float32(math.sin(math.pi)), 0.0, 0.5]
        assert obs[8] == np.float32(0.05) and 0.15 <= obs[6] <= 0.85 and info == {"captured": False}
        assert np.linalg.norm(obs[6:8] - obs[:2]) >= 0.055

    def test_moves_with_the_old_heading(self):
        # heading pi: the first step moves left by 0.15 * 0.05 whatever the turn; the turn shows in the observation
        env = robot()
        p = env._position.astype(np.float64)
        env.step(np.array([math.pi], dtype=np.float32))
        assert env._position.dtype == np.float64
        assert env._position.tolist() == pytest.approx([p[0] - 0.0075, p[1]], abs=1e-7)
        assert env._heading == wrap_angle(math.pi + math.pi * 0.05)

    def test_reward_before_capture(self):
        env = robot()
        _, reward, *_ = env.step(np.zeros(1, dtype=np.float32))
        offset = env._target[:2] - env._position
        error = abs(wrap_angle(math.atan2(offset[1], offset[0]) - env._heading))
        assert reward == pytest.approx(-np.linalg.norm(offset) - 0.2 * error / math.pi, abs=1e-12)

    def test_capture_pays_once(self):
        env = robot()
        env._target[:2] = env._position + np.array([-0.05, 0.0], dtype=np.float32)  # ahead, within 0.08
        env._target_velocity[:] = 0.0
        _, reward, terminated, _, info = env.step(np.zeros(1, dtype=np.float32))
        assert info == {"captured": True} and env._target[2] == 0.0 and not terminated
        assert 49.9 < reward < 50.0  # 50 less the distance before the capture
        _, reward, *_ = env.step(np.zeros(1, dtype=np.float32))
        assert reward == 0.0

    def test_goal_terminates(self):
        env = robot()
        env._position = np.array([0.04, 0.5], dtype=np.float32)
        _, _, terminated, truncated, _ = env.step(np.zeros(1, dtype=np.float32))
        assert terminated and not truncated

    def test_target_reflects_on_the_wall(self):
        env = robot()
        env._target[:2] = [0.051, 0.5]
        env._target_velocity = np.array([-0.12, 0.0], dtype=np.float32)
        env._target_speed = np.float32(0.12)
        env.np_random = np.random.default_rng(0)
        env._move_target()
        assert env._target[0] == np.float32(0.05) and env._target_velocity[0] > 0

    def test_in_goal(self):
        obs = np.zeros((2, 9), dtype=np.float32)
        obs[:, :2] = [[0.0, 0.46], [0.04, 0.54]]
        assert TreasureCollectingRobotEnv.in_goal(obs).tolist() == [True, False]

    def test_wrong_action_shape(self):
        with pytest.raises(ValueError, match=r"one turn rate; got shape \(2,\)"):
            robot().step(np.zeros(2, dtype=np.float32))

    def test_render_mode_refused(self):
        with pytest.raises(ValueError, match="render_mode must be None; got 'human'"):
            TreasureCollectingRobotEnv(render_mode="human")  # type: ignore[arg-type]

    def test_torchrl_specs(self):
        check_env_specs(make_gym_env(ROBOT_ID, num_envs=2, seed=0))
