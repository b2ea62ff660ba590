"""Which episode each env of a batch is in since ``env.reset()``: 0 for the first, then 1, 2, ..."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs.transforms import Transform

__all__ = ["EpisodeIndex"]


class EpisodeIndex(Transform):
    """Writes to ``out_key`` the index of each env's current episode: 0 after a full ``env.reset()``, +1 at each
    later (partial or automatic) reset of that env.

    It lets a module tell the steps of a sub-env's first episode from those a batched rollout with
    ``break_when_any_done=False`` takes after auto-resetting it (e.g. a
    :class:`~torchrl_multicalf.modules.simulator_critic.SimulatorCritic` with ``active_key`` then simulates only
    the first episodes, the ones a study counts). The entry is int64 with shape ``[*batch, 1]`` and, like
    :class:`~torchrl.envs.transforms.StepCounter`'s ``step_count``, is carried from step to step by the env.

    The transform counts: a reset with a ``"_reset"`` mask (a rollout's automatic reset of the envs that are done)
    increments the index where the mask is set; a reset without one (``env.reset()``) sets every index to 0.

    Why not TorchRL's :class:`~torchrl.envs.transforms.TrajCounter` (``traj_count < num_envs`` marks a first
    episode): its count is global and survives ``env.reset()``, so from an env's second rollout on no episode is a
    "first" one (measured with torchrl 0.14.1 on ``MockEnv([2, 3])``: the second 6-step rollout's counts are
    ``[[5, 5, 7, 7, 9, 9], [6, 6, 6, 8, 8, 8]]``; ``tests/envs/test_episode_index.py`` pins it).

    Keyword Args:
        out_key (NestedKey): the entry written. Defaults to ``"episode_index"``.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_multicalf.testing import MockEnv
        >>> env = TransformedEnv(MockEnv([2, 3]), EpisodeIndex())
        >>> ro = env.rollout(6, break_when_any_done=False)
        >>> ro["episode_index"].squeeze(-1).tolist()
        [[0, 0, 1, 1, 2, 2], [0, 0, 0, 1, 1, 1]]
    """

    def __init__(self, *, out_key: NestedKey = "episode_index") -> None:
        super().__init__(in_keys=[], out_keys=[out_key])
        self.out_key = out_key
        self._index: torch.Tensor | None = None

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        shape = (*tensordict_reset.batch_size, 1)
        reset = None if tensordict is None else tensordict.get("_reset", None)
        if reset is None or self._index is None or self._index.shape != shape:
            self._index = torch.zeros(shape, dtype=torch.int64, device=tensordict_reset.device)
        else:
            self._index = self._index + reset.reshape(shape).to(torch.int64)
        tensordict_reset.set(self.out_key, self._index.clone())
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.out_key, tensordict.get(self.out_key).clone())
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_key] = Unbounded(
            shape=(*observation_spec.shape, 1), dtype=torch.int64, device=observation_spec.device
        )
        return observation_spec
