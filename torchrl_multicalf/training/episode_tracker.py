"""Episode returns and lengths counted from collector batches, for envs without per-step bookkeeping."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey

__all__ = ["EpisodeTracker"]


class EpisodeTracker:
    """Returns and lengths of the episodes that end in each collector batch, carried across batches.

    What ``RewardSum`` and ``StepCounter`` report at the end of an episode, computed once per batch
    from ``("next", "reward")`` and ``("next", "done")`` instead of by two transforms on every env
    step (for ``make_gym_env(..., bookkeeping=False)``). The batch's last dimension is time and the
    leading ones index envs, as a ``Collector`` or a ``MultiSyncCollector(cat_results="stack")``
    deliver them; each env's unfinished episode carries over to the next batch, so the batches must
    come in order from one collector with a fixed env layout. Returns are summed in float64.

    Keyword Args:
        reward_key (NestedKey): the reward. Defaults to ``("next", "reward")``.
        done_key (NestedKey): the end-of-episode flag. Defaults to ``("next", "done")``.

    Examples:
        >>> from tensordict import TensorDict
        >>> tracker = EpisodeTracker()
        >>> def batch(reward, done):
        ...     r, d = torch.tensor(reward).unsqueeze(-1), torch.tensor(done).unsqueeze(-1)
        ...     return TensorDict({"next": {"reward": r, "done": d}}, batch_size=r.shape[:-1])
        >>> tracker.update(batch([[1.0, 2.0, 3.0], [1.0, 1.0, 1.0]], [[False, True, False], [False, False, False]]))
        (tensor([3.], dtype=torch.float64), tensor([2]))
        >>> tracker.update(batch([[4.0, 5.0, 6.0], [1.0, 1.0, 1.0]], [[True, False, False], [False, True, False]]))
        (tensor([7., 5.], dtype=torch.float64), tensor([2, 5]))
        >>> tracker.metrics(batch([[1.0, 1.0, 1.0], [2.0, 2.0, 2.0]], [[True, False, False], [False, False, True]]))
        {'train/reward': 9.5, 'train/episode_length': 3.5}
    """

    def __init__(self, *, reward_key: NestedKey = ("next", "reward"), done_key: NestedKey = ("next", "done")) -> None:
        self.reward_key = reward_key
        self.done_key = done_key
        self._carry_return: torch.Tensor | None = None  # per env: the unfinished episode's return so far
        self._carry_length: torch.Tensor | None = None

    def update(self, batch: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        """The returns (float64) and lengths (int64) of the episodes that end in ``batch``.

        Ordered env by env, then by time. Both are empty when no episode ends.
        """
        if batch.batch_dims < 1:
            raise ValueError(f"batch must have a time dimension; got batch_size={tuple(batch.batch_size)}.")
        reward = batch.get(self.reward_key)
        done = batch.get(self.done_key)
        if reward.numel() != batch.numel():  # its leading dims are the batch's (TensorDict checks that)
            raise ValueError(
                f"{self.reward_key!r} must hold one reward per frame of batch_size={tuple(batch.batch_size)}; "
                f"got shape {tuple(reward.shape)}."
            )
        steps = batch.batch_size[-1]
        reward = reward.reshape(-1, steps).double()
        done = done.reshape(-1, steps)
        num_envs = reward.shape[0]
        if self._carry_return is None:
            self._carry_return = torch.zeros(num_envs, dtype=torch.float64)
            self._carry_length = torch.zeros(num_envs, dtype=torch.int64)
        assert self._carry_length is not None
        if self._carry_return.shape[0] != num_envs:
            raise ValueError(
                f"batch holds {num_envs} envs, the earlier batches held {self._carry_return.shape[0]}; "
                "use one tracker per collector."
            )
        cumulative = reward.cumsum(-1)
        env_idx, time_idx = done.nonzero(as_tuple=True)  # row-major: env by env, then by time
        first = torch.ones_like(env_idx, dtype=torch.bool)
        first[1:] = env_idx[1:] != env_idx[:-1]  # the env's first episode end in this batch
        previous = torch.where(first, -1, time_idx.roll(1))  # the previous end in the same env, or -1
        before = torch.where(first, 0.0, cumulative[env_idx, previous.clamp(min=0)])
        returns = cumulative[env_idx, time_idx] - before + torch.where(first, self._carry_return[env_idx], 0.0)
        lengths = time_idx - previous + torch.where(first, self._carry_length[env_idx], 0)
        # what is left open at the batch's end
        last = torch.full((num_envs,), -1, dtype=torch.int64).scatter_reduce(0, env_idx, time_idx, reduce="amax")
        ended = last >= 0
        tail_start = torch.where(ended, cumulative[torch.arange(num_envs), last.clamp(min=0)], 0.0)
        tail = cumulative[:, -1] - tail_start
        self._carry_return = torch.where(ended, tail, self._carry_return + tail)
        self._carry_length = torch.where(ended, steps - 1 - last, self._carry_length + steps)
        return returns, lengths

    def metrics(self, batch: TensorDictBase, prefix: str = "train/") -> dict[str, float]:
        """:meth:`update`, as the training scripts log it: ``{prefix}reward`` and ``{prefix}episode_length``,
        the means over the episodes that end in ``batch`` (an empty dict when none does)."""
        returns, lengths = self.update(batch)
        if not len(lengths):
            return {}
        return {f"{prefix}reward": returns.mean().item(), f"{prefix}episode_length": lengths.double().mean().item()}
