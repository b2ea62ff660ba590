"""A time-aware observation, ``cat(observation, t / T)``, composed from TorchRL's own transforms."""

from __future__ import annotations

import functools

import torch
from tensordict.utils import NestedKey
from torchrl.envs import CatTensors, Compose, StepCounter, UnaryTransform

__all__ = ["TimeFraction"]


def _fraction(step_count: torch.Tensor, *, max_steps: int) -> torch.Tensor:
    return step_count.to(torch.get_default_dtype()) / max_steps


class TimeFraction(Compose):
    r"""Appends the elapsed fraction of the horizon, :math:`t / T`, to the observation.

    .. math::

        o'_t = \big[\,o_t,\ t / T\,\big]

    with :math:`t` the steps since the episode's reset (0 on reset, :math:`T` after the :math:`T`-th step). With a
    fixed horizon the time left is part of the state, and a constraint on how the episode ends depends on it: the
    CALF wrapper's Lagrangian baselines make the observation time-aware this way. TorchRL has no single transform
    for it, so this is TorchRL's own three in a :class:`~torchrl.envs.Compose` (as TorchRL builds ``R3MTransform``):
    :class:`~torchrl.envs.StepCounter` counts :math:`t`, :class:`~torchrl.envs.UnaryTransform` writes
    :math:`t / T` under ``time_key``, :class:`~torchrl.envs.CatTensors` appends it to ``in_key`` under
    ``out_key``. Every spec, reset and batched-env path is theirs.

    Put it after ``DoubleToFloat`` (the fraction is in the default dtype) and after transforms that read the
    untimed state (:class:`~torchrl_multicalf.objectives.TerminalCost`'s goal test). The env's own time limit
    truncates (a Gymnasium ``TimeLimit``); ``truncate=True`` makes the step counter truncate at :math:`T` too.

    Args:
        max_steps (int): the horizon :math:`T`, a positive int.

    Keyword Args:
        in_key (NestedKey): the observation. Defaults to ``"observation"``.
        out_key (NestedKey, optional): where the timed observation goes. Defaults to ``None``: ``in_key``,
            replaced (an env that reads its own observation back from the tensordict, such as
            :class:`~torchrl_multicalf.testing.MockEnv`, needs another key).
        time_key (NestedKey): where :math:`t / T` alone goes. Defaults to ``"time_fraction"``.
        step_count_key (str): the step counter's key. Defaults to ``"step_count"``.
        truncate (bool): the counter also truncates the episode at ``max_steps``. Defaults to ``False``.

    Examples:
        >>> from torchrl.envs import TransformedEnv, check_env_specs
        >>> from torchrl_multicalf.testing import MockEnv
        >>> env = TransformedEnv(MockEnv([3]), TimeFraction(4, out_key="timed"))   # episodes of 3 steps, T = 4
        >>> check_env_specs(env)
        >>> ro = env.rollout(4, lambda td: td.set("action", torch.ones(1, 1)), break_when_any_done=False)
        >>> ro["timed"][0].tolist()           # [t, x] from MockEnv, then t / T; the 4th step starts a new episode
        [[0.0, 0.0, 0.0], [1.0, 1.0, 0.25], [2.0, 2.0, 0.5], [0.0, 0.0, 0.0]]
        >>> ro["next", "time_fraction"].flatten().tolist()
        [0.25, 0.5, 0.75, 0.25]
    """

    def __init__(
        self,
        max_steps: int,
        *,
        in_key: NestedKey = "observation",
        out_key: NestedKey | None = None,
        time_key: NestedKey = "time_fraction",
        step_count_key: str = "step_count",
        truncate: bool = False,
    ) -> None:
        if isinstance(max_steps, bool) or not isinstance(max_steps, int) or max_steps < 1:
            raise ValueError(f"max_steps must be a positive int (the horizon T); got {max_steps!r}.")
        if not isinstance(truncate, bool):
            raise TypeError(f"truncate must be True or False; got {truncate!r}.")
        out_key = in_key if out_key is None else out_key
        super().__init__(
            StepCounter(max_steps if truncate else None, step_count_key=step_count_key),
            UnaryTransform(
                in_keys=[step_count_key], out_keys=[time_key], fn=functools.partial(_fraction, max_steps=max_steps)
            ),
            CatTensors(in_keys=[in_key, time_key], out_key=out_key, del_keys=False, sort=False),
        )
        self.max_steps = max_steps
