"""Episode statistics never sum rewards across episode boundaries."""

from __future__ import annotations

import torch

from torchrl_multicalf.evaluation.episodes import (
    base_action_stats,
    deterministic_rollout,
    episode_results,
    finished_mask,
    first_episode_mask,
    first_episode_stats,
)
from torchrl_multicalf.testing import ConstantActor, MockEnv


class TestFirstEpisodeStats:
    def test_no_summing_across_auto_resets(self):
        # The authors' research code summed 1000 steps across auto-resets. Here env 0's
        # episode lasts 2 steps (return 2 * 0.5) even though the rollout runs 7 steps.
        ro = MockEnv([2, 7]).rollout(7, ConstantActor([0.5]), break_when_any_done=False)
        returns, lengths, finished = first_episode_stats(ro)
        assert returns.tolist() == [1.0, 3.5]
        assert lengths.tolist() == [2, 7]
        assert finished.tolist() == [True, True]

    def test_unfinished(self):
        ro = MockEnv([9]).rollout(4, ConstantActor([1.0]), break_when_any_done=False)
        returns, lengths, finished = first_episode_stats(ro)
        assert (returns.tolist(), lengths.tolist(), finished.tolist()) == ([4.0], [4], [False])

    def test_mask_batch_dims(self):
        done = torch.zeros(2, 3, 4, 1, dtype=torch.bool)
        done[1, 2, 1] = True
        mask = first_episode_mask(done)
        assert mask[1, 2].squeeze(-1).tolist() == [True, True, False, False]
        assert bool(mask[0].all())


class TestFirstEpisodeFalls:
    def test_termination_is_a_fall_truncation_is_not(self):
        from tensordict import TensorDict

        from torchrl_multicalf.evaluation.episodes import first_episode_falls

        done = torch.zeros(3, 5, 1, dtype=torch.bool)
        term = torch.zeros(3, 5, 1, dtype=torch.bool)
        done[0, 1] = term[0, 1] = True  # env 0 falls at step 1
        done[1, 4] = True  # env 1 is truncated at step 4
        done[2, 2] = True  # env 2: truncated first, then falls in its second episode
        done[2, 4] = term[2, 4] = True
        ro = TensorDict({"next": {"done": done, "terminated": term}}, batch_size=[3, 5])
        assert first_episode_falls(ro).tolist() == [True, False, False]

    def test_mock_env_rollout(self):
        from torchrl_multicalf.evaluation.episodes import first_episode_falls

        # MockEnv terminates an episode at its length: env 0 ends (twice) within 5 steps, env 1 never does
        ro = MockEnv([2, 9]).rollout(5, ConstantActor([0.5]), break_when_any_done=False)
        assert first_episode_falls(ro).tolist() == [True, False]


class TestEpisodeResults:
    def test_lists_of_the_first_episodes(self):
        ro = MockEnv([2, 5, 9]).rollout(6, ConstantActor([0.5]), break_when_any_done=False)
        assert episode_results(ro) == {
            "returns": [1.0, 2.5, 3.0],
            "lengths": [2, 5, 6],
            "falls": [True, True, False],  # MockEnv's episodes end by termination; the third had not ended
            "finished": [True, True, False],
        }

    def test_finished_mask(self):
        assert finished_mask({"returns": [1.0, 2.0, 3.0], "finished": [True, False, True]}).tolist() == [
            True,
            False,
            True,
        ]
        # results written before the flag was kept: every episode counts
        mask = finished_mask({"returns": [1.0, 2.0]})
        assert (mask.dtype, mask.tolist()) == (torch.bool, [True, True])


def test_base_action_stats_count_the_first_episode_only():
    use = torch.tensor([[1, 1, 0, 1, 1], [0, 0, 0, 0, 0], [0, 0, 0, 0, 1]], dtype=torch.bool)
    alive = torch.tensor([[1, 1, 1, 1, 0], [1, 1, 1, 1, 1], [1, 1, 1, 1, 1]], dtype=torch.bool)
    assert base_action_stats(use, alive) == {
        "base_count_mean": float(torch.tensor(4 / 3, dtype=torch.float32)),  # a float32 mean, as results.json has it
        "base_count_max": 3,
        "base_count_per_episode": [3, 0, 1],
        "last_base_step": [3, -1, 4],
    }


def test_deterministic_rollout_is_envs_rollout_and_shows_its_steps(capsys):
    expected = MockEnv([2, 3]).rollout(5, ConstantActor([0.5]), break_when_any_done=False)
    ro = deterministic_rollout(MockEnv([2, 3]), 5, ConstantActor([0.5]), desc="mock (2 episodes)")
    assert ro.batch_size == torch.Size([2, 5])
    assert torch.equal(ro["next", "reward"], expected["next", "reward"])
    assert torch.equal(ro["next", "done"], expected["next", "done"])
    err = capsys.readouterr().err
    assert "mock (2 episodes): 100%|" in err and "| 5/5 [" in err
    deterministic_rollout(MockEnv([2]), 3, ConstantActor([0.5]), progress_bar=False)
    assert capsys.readouterr().err == ""
