"""Episode statistics never sum rewards across episode boundaries."""

from __future__ import annotations

import torch

from torchrl_multicalf.experiments.evaluation import first_episode_mask, first_episode_stats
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

        from torchrl_multicalf.experiments.evaluation import first_episode_falls

        done = torch.zeros(3, 5, 1, dtype=torch.bool)
        term = torch.zeros(3, 5, 1, dtype=torch.bool)
        done[0, 1] = term[0, 1] = True  # env 0 falls at step 1
        done[1, 4] = True  # env 1 is truncated at step 4
        done[2, 2] = True  # env 2: truncated first, then falls in its second episode
        done[2, 4] = term[2, 4] = True
        ro = TensorDict({"next": {"done": done, "terminated": term}}, batch_size=[3, 5])
        assert first_episode_falls(ro).tolist() == [True, False, False]

    def test_mock_env_rollout(self):
        from torchrl_multicalf.experiments.evaluation import first_episode_falls

        # MockEnv terminates an episode at its length: env 0 ends (twice) within 5 steps, env 1 never does
        ro = MockEnv([2, 9]).rollout(5, ConstantActor([0.5]), break_when_any_done=False)
        assert first_episode_falls(ro).tolist() == [True, False]
