"""The largest value an entry took so far in the episode (e.g. the worst distance from the goal set)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey, expand_as_right
from torchrl.data import Composite
from torchrl.envs import Transform

__all__ = ["EpisodeMax"]


class EpisodeMax(Transform):
    r"""Writes the running maximum of ``in_key`` over the current episode, initial state included.

    At a reset, the maximum restarts from the new episode's first value (per sub-env: envs that are
    not being reset keep theirs); at every step it becomes :math:`\max(m_t, x_{t+1})`. It is the
    ``RewardSum`` of maxima: read it at ``("next", out_key)`` where ``done`` is set to get each
    finished episode's worst value, e.g. the worst distance from the goal set (Theorem 2's overshoot).
    Put it after the transform that writes ``in_key``.

    Args:
        in_key (NestedKey): the entry to track, shape ``[..., 1]``. Defaults to ``"goal_distance"``.
        out_key (NestedKey): where the maximum goes. Defaults to ``"episode_max_" + in_key``.

    Examples:
        >>> from torchrl.envs import StepCounter, TransformedEnv
        >>> from torchrl_multicalf.envs.linear_system import LinearSystemEnv
        >>> env = TransformedEnv(LinearSystemEnv(batch_size=[2]), StepCounter(3))
        >>> env.append_transform(EpisodeMax())
        TransformedEnv(...)
        >>> _ = env.set_seed(0)
        >>> ro = env.rollout(5, break_when_any_done=False)   # the envs restart after 3 steps
        >>> d, m = ro["next", "goal_distance"], ro["next", "episode_max_goal_distance"]
        >>> bool((m[:, 2] == torch.maximum(ro["goal_distance"][:, 0], d[:, :3].amax(1))).all())
        True
    """

    def __init__(self, in_key: NestedKey = "goal_distance", out_key: NestedKey | None = None) -> None:
        if out_key is None:
            out_key = (
                f"episode_max_{in_key}" if isinstance(in_key, str) else (*in_key[:-1], f"episode_max_{in_key[-1]}")
            )
        super().__init__(in_keys=[in_key], out_keys=[out_key])

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        value = tensordict_reset.get(self.in_keys[0])
        if tensordict is not None:
            previous = tensordict.get(self.out_keys[0], None)
            reset = tensordict.get("_reset", None)
            if previous is not None and reset is not None:
                value = torch.where(expand_as_right(reset, value), value, previous)
        tensordict_reset.set(self.out_keys[0], value.clone())
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        value = next_tensordict.get(self.in_keys[0])
        previous = tensordict.get(self.out_keys[0], None)
        next_tensordict.set(self.out_keys[0], value.clone() if previous is None else torch.maximum(previous, value))
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = observation_spec[self.in_keys[0]].clone()
        return observation_spec
