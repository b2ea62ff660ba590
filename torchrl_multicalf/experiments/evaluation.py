"""Episode statistics from batched rollouts: first-episode returns, lengths, bootstrap intervals."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase

__all__ = ["first_episode_falls", "first_episode_mask", "first_episode_stats"]


def first_episode_mask(done: torch.Tensor, *, time_dim: int = -2) -> torch.Tensor:
    """True at every step that belongs to each env's first episode (the done step included).

    A batched rollout with ``break_when_any_done=False`` auto-resets finished envs; this keeps
    episodes apart instead of summing rewards across their boundaries (the authors' research code
    summed across them).

    Args:
        done (torch.Tensor): ``("next", "done")`` of a rollout, shape ``[*B, T, 1]``.

    Keyword Args:
        time_dim (int): the time dimension. Defaults to ``-2``.

    Examples:
        >>> done = torch.tensor([[0, 1, 0, 1], [0, 0, 0, 0]], dtype=torch.bool).unsqueeze(-1)
        >>> first_episode_mask(done).squeeze(-1).int().tolist()
        [[1, 1, 0, 0], [1, 1, 1, 1]]
    """
    done = done.to(torch.int64)
    before = done.cumsum(time_dim) - done
    return before == 0


def first_episode_stats(
    rollout: TensorDictBase, *, reward_key=("next", "reward"), done_key=("next", "done")
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-env return, length and completion flag of the first episode in a ``[*B, T]`` rollout.

    Args:
        rollout (TensorDictBase): output of ``env.rollout(..., break_when_any_done=False)``.

    Keyword Args:
        reward_key (NestedKey): reward entry. Defaults to ``("next", "reward")``.
        done_key (NestedKey): done entry. Defaults to ``("next", "done")``.

    Returns:
        ``(returns, lengths, finished)`` of shape ``[*B]``: ``finished`` is False for an env whose
        first episode had not ended when the rollout stopped.

    Examples:
        >>> from tensordict import TensorDict
        >>> done = torch.tensor([[0, 1, 0], [0, 0, 0]], dtype=torch.bool).unsqueeze(-1)
        >>> rew = torch.tensor([[1.0, 2.0, 4.0], [1.0, 1.0, 1.0]]).unsqueeze(-1)
        >>> ro = TensorDict({"next": {"done": done, "reward": rew}}, batch_size=[2, 3])
        >>> [t.tolist() for t in first_episode_stats(ro)]
        [[3.0, 3.0], [2, 3], [True, False]]
    """
    done = rollout.get(done_key)
    reward = rollout.get(reward_key)
    mask = first_episode_mask(done)
    returns = (reward * mask).sum((-2, -1))
    lengths = mask.sum((-2, -1))
    finished = done.any(-2).squeeze(-1)
    return returns, lengths, finished


def first_episode_falls(rollout: TensorDictBase, *, terminated_key=("next", "terminated")) -> torch.Tensor:
    """Per-env flag: the first episode ended by termination (a fall), not by truncation or the rollout's end.

    Args:
        rollout (TensorDictBase): output of ``env.rollout(..., break_when_any_done=False)``.

    Keyword Args:
        terminated_key (NestedKey): the termination entry. Defaults to ``("next", "terminated")``.

    Examples:
        >>> from tensordict import TensorDict
        >>> done = torch.tensor([[0, 1, 0], [0, 0, 1], [0, 0, 0]], dtype=torch.bool).unsqueeze(-1)
        >>> term = torch.tensor([[0, 1, 0], [0, 0, 0], [0, 0, 0]], dtype=torch.bool).unsqueeze(-1)
        >>> ro = TensorDict({"next": {"done": done, "terminated": term}}, batch_size=[3, 3])
        >>> first_episode_falls(ro).tolist()   # env 1 was truncated, env 2 never ended
        [True, False, False]
    """
    mask = first_episode_mask(rollout.get(("next", "done")))
    return (rollout.get(terminated_key) & mask).any(-2).squeeze(-1)
