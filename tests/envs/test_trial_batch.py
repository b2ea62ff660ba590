import numpy as np
import pytest
import torch

from torchrl_multicalf.envs import CARTPOLE_SWING_UP_ID, ROBOT_ID, TrialBatch
from torchrl_multicalf.envs.trial_batch import trial_actions


class TestTrialBatch:
    def test_an_ended_trial_is_held(self):
        # the robot's first two published trials end at 103 and 90 steps under its controller; with zero action they
        # run to a horizon of 5: every later step gives reward 0 and the last observation again
        trials = TrialBatch(ROBOT_ID, [20260801, 20260802], horizon=5)
        trials.reset()
        for _ in range(5):
            last, _, _, truncated = trials.step(np.zeros((2, 1), dtype=np.float32))
        assert truncated.tolist() == [True, True] and trials.ended.tolist() == [True, True]
        obs, reward, terminated, truncated = trials.step(np.ones((2, 1), dtype=np.float32))
        assert np.array_equal(obs, last) and reward.tolist() == [0.0, 0.0]
        assert terminated.tolist() == [False, False] and truncated.tolist() == [True, True]
        assert trials.lengths.tolist() == [5, 5]

    def test_reset_starts_again(self):
        trials = TrialBatch(ROBOT_ID, [7], horizon=2)
        first = trials.reset()
        trials.step(np.ones((1, 1), dtype=np.float32))
        trials.step(np.ones((1, 1), dtype=np.float32))
        assert np.array_equal(trials.reset(), first) and trials.lengths.tolist() == [0] and not trials.ended.any()

    def test_cartpole_is_the_env(self):
        # the cart-pole's vectorised path steps each trial as its own gym.make env does
        import gymnasium as gym

        trials = TrialBatch(CARTPOLE_SWING_UP_ID, [3, 4], horizon=50)
        obs = trials.reset()
        envs = [gym.make(CARTPOLE_SWING_UP_ID) for _ in range(2)]
        ref = np.stack([env.reset(seed=s)[0] for env, s in zip(envs, (3, 4), strict=True)])
        assert np.array_equal(obs, ref)
        for t in range(50):
            action = np.full((2, 1), 5.0 * np.sin(t), dtype=np.float32)
            obs, reward, _, truncated = trials.step(action)
            steps = [env.step(a) for env, a in zip(envs, action, strict=True)]
            assert np.array_equal(obs, np.stack([s[0] for s in steps]).astype(np.float32))
            assert reward.tolist() == [float(np.float32(s[1])) for s in steps]
        assert truncated.tolist() == [True, True]

    def test_horizon_defaults_to_the_registered_limit(self):
        assert TrialBatch(ROBOT_ID, [1]).horizon == 1000 and TrialBatch(ROBOT_ID, [1], horizon=5000).horizon == 1000

    def test_bad_arguments(self):
        with pytest.raises(ValueError, match="seeds must hold at least one trial's seed"):
            TrialBatch(ROBOT_ID, [])
        with pytest.raises(TypeError, match="seeds must be a sequence of int .* got int"):
            TrialBatch(ROBOT_ID, 3)  # type: ignore[arg-type]
        with pytest.raises(ValueError, match="horizon must be a positive int or None; got 0"):
            TrialBatch(ROBOT_ID, [1], horizon=0)
        with pytest.raises(RuntimeError, match="TrialBatch.step before reset"):
            TrialBatch(ROBOT_ID, [1]).step(np.zeros((1, 1)))


class TestTrialActions:
    def test_dtypes(self):
        assert trial_actions(torch.ones(2, 1, dtype=torch.float64), 2).dtype == np.float64
        assert trial_actions(np.ones(2, dtype=np.float16), 2).dtype == np.float32
        assert trial_actions(torch.ones(2), 2).shape == (2, 1)
