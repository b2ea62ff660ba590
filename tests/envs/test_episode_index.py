"""EpisodeIndex: 0 in each env's first episode after env.reset(), +1 at each automatic reset of that env."""

from __future__ import annotations

import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_multicalf.envs.episode_index import EpisodeIndex
from torchrl_multicalf.evaluation.episodes import first_episode_mask
from torchrl_multicalf.testing import MockEnv


class TestEpisodeIndex:
    def test_counts_each_envs_episodes(self):
        env = TransformedEnv(MockEnv([2, 3, 7]), EpisodeIndex())
        ro = env.rollout(7, break_when_any_done=False)
        assert ro["episode_index"].squeeze(-1).tolist() == [
            [0, 0, 1, 1, 2, 2, 3],
            [0, 0, 0, 1, 1, 1, 2],
            [0, 0, 0, 0, 0, 0, 0],
        ]
        assert ro["next", "episode_index"].squeeze(-1).tolist() == ro["episode_index"].squeeze(-1).tolist()
        # index 0 marks exactly the steps first_episode_mask counts
        first = first_episode_mask(ro["next", "done"]).squeeze(-1)
        assert (ro["episode_index"].squeeze(-1) == 0).tolist() == first.tolist()

    def test_full_reset_starts_again_at_zero(self):
        env = TransformedEnv(MockEnv([1, 2]), EpisodeIndex())
        env.rollout(4, break_when_any_done=False)
        td = env.reset()
        assert td["episode_index"].squeeze(-1).tolist() == [0, 0]
        ro = env.rollout(2, break_when_any_done=False, auto_reset=False, tensordict=td)
        assert ro["episode_index"].squeeze(-1).tolist() == [[0, 1], [0, 0]]

    def test_spec(self):
        env = TransformedEnv(MockEnv([2, 3]), EpisodeIndex(out_key="k"))
        spec = env.observation_spec["k"]
        assert spec.shape == (2, 1) and spec.dtype == torch.int64
        check_env_specs(env)


def test_why_not_trajcounter():
    # TorchRL's TrajCounter counts trajectories globally and does not restart at env.reset(): from a second rollout on,
    # "traj_count < num_envs" marks no first episode. If TorchRL changes this, EpisodeIndex can give way to it.
    from torchrl.envs import TrajCounter

    env = TransformedEnv(MockEnv([2, 3]), TrajCounter())
    env.rollout(6, break_when_any_done=False)
    second = env.rollout(6, break_when_any_done=False)["traj_count"].squeeze(-1).tolist()
    assert second == [[5, 5, 7, 7, 9, 9], [6, 6, 6, 8, 8, 8]]
