"""Episode statistics from batched rollouts: first-episode returns, lengths, falls and base actions."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from typing import Any

import torch
import tqdm
from tensordict import TensorDictBase
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type

__all__ = [
    "base_action_stats",
    "deterministic_rollout",
    "episode_results",
    "finished_mask",
    "first_episode_falls",
    "first_episode_mask",
    "first_episode_stats",
]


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


def episode_results(rollout: TensorDictBase) -> dict[str, list]:
    """Per-episode ``returns``, ``lengths``, ``falls`` (terminated) and ``finished`` (ended within the rollout) of
    each env's first episode, as lists (what ``scripts/evaluate.py`` keeps and caches).

    An unfinished episode's return is a partial sum: the tables leave it out and count it (:func:`finished_mask`).

    Args:
        rollout (TensorDictBase): output of ``env.rollout(..., break_when_any_done=False)``, with
            ``("next", "terminated")``.

    Examples:
        >>> from tensordict import TensorDict
        >>> done = torch.tensor([[0, 1, 0], [0, 0, 0]], dtype=torch.bool).unsqueeze(-1)
        >>> rew = torch.tensor([[1.0, 2.0, 4.0], [1.0, 1.0, 1.0]]).unsqueeze(-1)
        >>> ro = TensorDict({"next": {"done": done, "terminated": done, "reward": rew}}, batch_size=[2, 3])
        >>> episode_results(ro)
        {'returns': [3.0, 3.0], 'lengths': [2, 3], 'falls': [True, False], 'finished': [True, False]}
    """
    returns, lengths, finished = first_episode_stats(rollout)
    out = {
        "returns": returns.reshape(-1).tolist(),
        "lengths": lengths.reshape(-1).tolist(),
        "falls": first_episode_falls(rollout).reshape(-1).tolist(),
        "finished": finished.reshape(-1).tolist(),
    }
    if ("next", "in_goal") in rollout.keys(True):  # a goal flag (GoalFlag): in the goal set at the episode's last step
        mask = first_episode_mask(rollout.get(("next", "done")))
        last = (mask.cumsum(-2) == mask.sum(-2, keepdim=True)) & mask
        out["goal"] = (rollout.get(("next", "in_goal")) & last).any(-2).reshape(-1).tolist()
    return out


def finished_mask(episodes: Mapping[str, Sequence[Any]]) -> torch.Tensor:
    """Which episodes ended within the rollout (all of them for results written before the flag was kept).

    Args:
        episodes (dict): per-episode lists, as :func:`episode_results` gives them.

    Examples:
        >>> finished_mask({"returns": [1.0, 2.0], "finished": [True, False]}).tolist()
        [True, False]
        >>> finished_mask({"returns": [1.0, 2.0]}).tolist()
        [True, True]
    """
    return torch.tensor(episodes.get("finished", [True] * len(episodes["returns"])), dtype=torch.bool)


def base_action_stats(use_base: torch.Tensor, alive: torch.Tensor) -> dict[str, Any]:
    """How often the base acted in each first episode: per-episode counts, their mean and max, the last step.

    Args:
        use_base (torch.Tensor): whether the base's action was taken, ``[N, T]`` bool.
        alive (torch.Tensor): whether the step belongs to the env's first episode (:func:`first_episode_mask`),
            ``[N, T]`` bool.

    Returns:
        ``base_count_mean``, ``base_count_max``, ``base_count_per_episode`` and ``last_base_step`` (``-1`` for an
        episode in which the base never acted).

    Examples:
        >>> use = torch.tensor([[1, 0, 1, 1], [0, 0, 0, 0]], dtype=torch.bool)
        >>> alive = torch.tensor([[1, 1, 1, 0], [1, 1, 1, 1]], dtype=torch.bool)
        >>> base_action_stats(use, alive)
        {'base_count_mean': 1.0, 'base_count_max': 2, 'base_count_per_episode': [2, 0], 'last_base_step': [2, -1]}
    """
    used = use_base & alive
    counts = used.sum(-1)
    return {
        "base_count_mean": float(counts.float().mean()),
        "base_count_max": int(counts.max()),
        "base_count_per_episode": counts.tolist(),
        "last_base_step": [int(torch.nonzero(r).max()) if r.any() else -1 for r in used],
    }


@torch.no_grad()
def deterministic_rollout(
    env: EnvBase, steps: int, policy: Callable, *, desc: str = "policy", progress_bar: bool = True
) -> TensorDictBase:
    """One deterministic batched rollout of ``steps`` steps (finished sub-envs reset), with a progress bar.

    Args:
        env (EnvBase): the (batched) env.
        steps (int): the rollout's length.
        policy (callable): the policy.

    Keyword Args:
        desc (str): the progress bar's label. Defaults to ``"policy"``.
        progress_bar (bool): show a tqdm bar over the steps (on stderr). Defaults to ``True``.

    Examples:
        >>> from torchrl_multicalf.testing import ConstantActor, MockEnv
        >>> ro = deterministic_rollout(MockEnv([2, 3]), 4, ConstantActor([0.5]), progress_bar=False)
        >>> ro.batch_size, first_episode_stats(ro)[1].tolist()
        (torch.Size([2, 4]), [2, 3])
    """
    with tqdm.tqdm(total=steps, desc=desc, unit="step", disable=not progress_bar) as bar:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            rollout = env.rollout(steps, policy, break_when_any_done=False, callback=lambda *_: bar.update())
        bar.update(steps - bar.n)  # the rollout calls back between steps, not after the last one
    return rollout
