"""EpisodeTracker: episode returns and lengths from batches, against RewardSum/StepCounter and by hand."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.collectors import Collector

from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.training.episode_tracker import EpisodeTracker


def batch(reward, done):
    r = torch.tensor(reward, dtype=torch.float32).unsqueeze(-1)
    d = torch.tensor(done).unsqueeze(-1)
    return TensorDict({"next": {"reward": r, "done": d}}, batch_size=r.shape[:-1])


class TestEpisodeTracker:
    def test_episode_across_three_batches(self):
        tracker = EpisodeTracker()
        returns, lengths = tracker.update(batch([1.0, 2.0], [False, False]))
        assert returns.tolist() == [] and lengths.tolist() == []
        assert returns.dtype == torch.float64 and lengths.dtype == torch.int64
        tracker.update(batch([3.0, 4.0], [False, False]))
        returns, lengths = tracker.update(batch([5.0, 6.0, 7.0], [True, False, True]))
        assert returns.tolist() == [15.0, 13.0] and lengths.tolist() == [5, 2]
        returns, lengths = tracker.update(batch([1.0], [True]))
        assert returns.tolist() == [1.0] and lengths.tolist() == [1]

    def test_several_envs_keep_their_own_episodes(self):
        tracker = EpisodeTracker()
        tracker.update(batch([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]], [[False, True], [False, False], [True, True]]))
        returns, lengths = tracker.update(
            batch([[1.0, 1.0], [2.0, 2.0], [3.0, 3.0]], [[True, True], [False, True], [False, False]])
        )
        # env 0: one open step + 1 then a one-step episode; env 1: the four steps since the start; env 2: none
        assert returns.tolist() == [1.0, 1.0, 8.0] and lengths.tolist() == [1, 1, 4]

    def test_metrics_are_the_means_the_scripts_log(self):
        tracker = EpisodeTracker()
        assert tracker.metrics(batch([[1.0, 2.0], [3.0, 4.0]], [[False, False], [False, True]])) == {
            "train/reward": 7.0,
            "train/episode_length": 2.0,
        }
        # env 0's episode is 4 steps long when it ends (1 + 2 carried, then 5 + 6); env 1's second one 2 steps
        assert tracker.metrics(batch([[5.0, 6.0], [1.0, 1.0]], [[False, True], [False, True]]), prefix="x/") == {
            "x/reward": 8.0,
            "x/episode_length": 3.0,
        }
        assert tracker.metrics(batch([[1.0], [1.0]], [[False], [False]])) == {}

    def test_leading_dims_are_flattened(self):
        tracker = EpisodeTracker()
        reward = [[[1.0, 2.0]], [[3.0, 4.0]]]  # [workers, envs, time]
        done = [[[False, True]], [[True, True]]]
        returns, lengths = tracker.update(batch(reward, done))
        assert returns.tolist() == [3.0, 3.0, 4.0] and lengths.tolist() == [2, 1, 1]

    @pytest.mark.mujoco
    @pytest.mark.parametrize("num_envs", [1, 2])
    def test_matches_rewardsum_and_stepcounter(self, num_envs):
        # random Hopper-v5 actions over 12 batches of 60 frames: many episodes cross batch ends
        env = make_gym_env("Hopper-v5", num_envs=num_envs, max_episode_steps=50, seed=0)
        torch.manual_seed(0)
        collector = Collector(env, None, frames_per_batch=60 * num_envs, total_frames=720 * num_envs)
        tracker = EpisodeTracker()
        ended = 0
        for data in collector:
            returns, lengths = tracker.update(data)
            done = data["next", "done"]
            torch.testing.assert_close(returns.float(), data["next", "episode_reward"][done], rtol=1e-5, atol=1e-4)
            assert lengths.tolist() == data["next", "step_count"][done].tolist()
            ended += len(lengths)
        collector.shutdown()
        assert ended >= 24 * num_envs

    def test_custom_keys(self):
        data = TensorDict({"r": torch.ones(3, 1), "end": torch.tensor([[False], [True], [False]])}, batch_size=[3])
        returns, lengths = EpisodeTracker(reward_key="r", done_key="end").update(data)
        assert returns.tolist() == [2.0] and lengths.tolist() == [2]

    def test_batch_without_time_dim(self):
        data = TensorDict({"next": {"reward": torch.ones(1), "done": torch.ones(1, dtype=torch.bool)}}, batch_size=[])
        with pytest.raises(ValueError, match=r"batch must have a time dimension; got batch_size=\(\)\."):
            EpisodeTracker().update(data)

    def test_reward_with_more_than_one_entry_per_frame(self):
        data = TensorDict(
            {"next": {"reward": torch.ones(4, 2), "done": torch.zeros(4, 1, dtype=torch.bool)}}, batch_size=[4]
        )
        with pytest.raises(
            ValueError, match=r"must hold one reward per frame of batch_size=\(4,\); got shape \(4, 2\)"
        ):
            EpisodeTracker().update(data)

    def test_env_layout_change(self):
        tracker = EpisodeTracker()
        tracker.update(batch([[1.0], [1.0]], [[False], [False]]))
        with pytest.raises(ValueError, match=r"batch holds 3 envs, the earlier batches held 2; use one tracker"):
            tracker.update(batch([[1.0], [1.0], [1.0]], [[False], [False], [False]]))
