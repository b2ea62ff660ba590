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
