import math

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from tests.envs.published_trials import published_rows, run_published
from torchrl_multicalf.controllers import TreasureCollectingRobotController
from torchrl_multicalf.envs import ROBOT_ID
from torchrl_multicalf.envs.treasure_collecting_robot import TreasureCollectingRobotEnv


class TestTreasureCollectingRobotController:
    def test_published_trials_bit_for_bit(self):
        # all 100 published fallback trials: returns and episode lengths (the goal terminates), goal on every trial
        rows = published_rows("robot_fallback_trials.txt")
        seeds = [int(s) for s, _, _ in rows]
        assert seeds == list(range(20260801, 20260901))
        returns, lengths, goal = run_published(
            ROBOT_ID, TreasureCollectingRobotController(), seeds, TreasureCollectingRobotEnv.in_goal
        )
        assert np.array_equal(returns, np.array([float(r) for _, r, _ in rows], dtype=np.float32))
        assert lengths.tolist() == [int(n) for _, _, n in rows]
        assert (lengths.min(), lengths.max()) == (89, 120)
        assert float(returns.mean(dtype=np.float64)) == -30.14648899078369  # main_results.csv
        assert float(1.96 * returns.astype(np.float64).std() / 10) == pytest.approx(8.395203535598178, rel=1e-12)
        assert goal.all()

    def test_numpy_float32_agrees(self):
        # torch's atan2 and remainder against NumPy's float32 arctan2 and % on 10,000 random observations
        rng = np.random.default_rng(0)
        obs = rng.uniform(-1, 1, size=(10_000, 9)).astype(np.float32)
        heading = np.arctan2(obs[:, 3:4], obs[:, 2:3])
        offset = obs[:, 4:6] - obs[:, 0:2]
        desired = np.arctan2(offset[:, 1:2], offset[:, 0:1])
        expected = np.clip((desired - heading + math.pi) % (2 * math.pi) - math.pi, -math.pi, math.pi)
        got = TreasureCollectingRobotController().turn_rate(torch.from_numpy(obs)).numpy()
        assert got.dtype == np.float32 and np.array_equal(got, expected)

    def test_hand_computed_turns(self):
        # at (0.5, 0.5) the goal (0, 0.5) is straight left: facing left no turn, facing up a quarter turn left
        obs = torch.zeros(3, 9)
        obs[:, 0:2] = torch.tensor([0.5, 0.5])
        obs[:, 4:6] = torch.tensor([0.0, 0.5])
        obs[:, 2:4] = torch.tensor([[-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
        out = TreasureCollectingRobotController()(TensorDict(observation=obs, batch_size=[3]))["action"]
        # float32: (pi/2 + pi) mod 2 pi - pi rounds to the float32 just below pi/2
        assert out.flatten().tolist() == [0.0, 1.570796251296997, -1.570796251296997]

    def test_gain_and_clip(self):
        obs = torch.zeros(1, 9)
        obs[0, 0:2] = torch.tensor([0.5, 0.5])
        obs[0, 4:6] = torch.tensor([0.0, 0.5])
        obs[0, 2:4] = torch.tensor([0.0, 1.0])
        assert TreasureCollectingRobotController(gain=3.0).turn_rate(obs).item() == pytest.approx(math.pi)

    def test_at_the_goal_keeps_heading(self):
        obs = torch.zeros(1, 9)
        obs[0, 0:2] = obs[0, 4:6] = torch.tensor([0.0, 0.5])
        obs[0, 2:4] = torch.tensor([0.0, 1.0])
        assert TreasureCollectingRobotController().turn_rate(obs).item() == 0.0

    def test_wrong_observation(self):
        with pytest.raises(ValueError, match=r"last dim at least 6\); got shape \(2, 4\)"):
            TreasureCollectingRobotController().turn_rate(torch.zeros(2, 4))

    def test_bad_clip(self):
        with pytest.raises(ValueError, match="max_turn must be positive; got -1.0"):
            TreasureCollectingRobotController(max_turn=-1.0)
