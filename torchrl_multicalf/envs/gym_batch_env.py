"""N Gymnasium envs stepped in one process by one TorchRL env: a batch without per-sub-env TorchRL overhead."""

from __future__ import annotations

from collections.abc import Mapping

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl._utils import seed_generator
from torchrl.data.utils import torch_to_numpy_dtype_dict
from torchrl.envs import EnvBase, GymWrapper

__all__ = ["GymBatchEnv"]


class GymBatchEnv(EnvBase):
    """``num_envs`` Gymnasium envs as one batched TorchRL env, stepped in a plain loop in this process.

    A :class:`~torchrl.envs.SerialEnv` of :class:`~torchrl.envs.GymEnv` pays TorchRL's per-env cost (specs,
    tensordicts, stacking) once per sub-env and step; this env builds one tensordict of batch ``[num_envs]``
    per step from NumPy buffers. It reproduces that ``SerialEnv`` exactly: each sub-env is
    ``gymnasium.make(env_name, **gym_kwargs)``, the specs are :class:`~torchrl.envs.GymWrapper`'s (expanded to
    the batch), actions go to Gymnasium as the action spec's NumPy dtype, rewards are cast to the reward spec's
    dtype, ``done = terminated | truncated``, and :meth:`set_seed` seeds sub-env ``i`` with the ``i``-th seed of
    the chain ``SerialEnv.set_seed`` uses (``seed``, ``seed_generator(seed)``, ...). Rollouts of both are
    therefore equal bit for bit (``tests/envs/test_gym_batch_env.py`` checks it on Hopper-v5, resets included).

    Partial resets (``"_reset"``) reset only the flagged sub-envs; the others keep their last observation.
    Gymnasium ``info`` entries are not read (as ``GymEnv`` without an info-dict reader). Box observation and
    action spaces only (a discrete or dict space is refused, naming it).

    Args:
        env_name (str): a Gymnasium id, e.g. ``"Hopper-v5"``.
        num_envs (int): number of sub-envs (the batch size).

    Keyword Args:
        gym_kwargs (dict, optional): passed to every ``gymnasium.make``. Defaults to ``None``.
        device (torch.device, optional): the env's device. Defaults to ``None``.

    Examples:
        >>> env = GymBatchEnv("Pendulum-v1", 3)
        >>> _ = env.set_seed(0)
        >>> rollout = env.rollout(4)
        >>> rollout.batch_size, rollout["next", "reward"].dtype
        (torch.Size([3, 4]), torch.float32)
    """

    def __init__(
        self,
        env_name: str,
        num_envs: int,
        *,
        gym_kwargs: Mapping | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(num_envs, int) or isinstance(num_envs, bool) or num_envs < 1:
            raise ValueError(f"num_envs must be a positive int; got {num_envs!r}.")
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self.env_name = env_name
        self.envs = [gym.make(env_name, **dict(gym_kwargs or {})) for _ in range(num_envs)]
        spaces = {"observation": self.envs[0].observation_space, "action": self.envs[0].action_space}
        for what, space in spaces.items():
            if not isinstance(space, gym.spaces.Box):
                raise ValueError(
                    f"GymBatchEnv steps Box spaces only; {env_name}'s {what} space is {space} "
                    "(use make_gym_env(..., batch_mode='serial'))."
                )
        single = GymWrapper(self.envs[0])  # only for its specs: it does not step or reset the env
        batch = (num_envs,)
        self.observation_spec = single.observation_spec.expand(*batch, *single.observation_spec.shape).clone()
        self.action_spec = single.action_spec.expand(*batch, *single.action_spec.shape).clone()
        self.reward_spec = single.reward_spec.expand(*batch, *single.reward_spec.shape).clone()
        self.done_spec = single.full_done_spec.expand(*batch, *single.full_done_spec.shape).clone()
        obs_spec = self.observation_spec["observation"]
        self._obs = np.zeros((num_envs, *obs_spec.shape[1:]), dtype=torch_to_numpy_dtype_dict[obs_spec.dtype])
        self._action_dtype = torch_to_numpy_dtype_dict[self.action_spec.dtype]
        self._reward_dtype = self.reward_spec.dtype
        self._reward = np.zeros(num_envs, dtype=np.float64)
        self._terminated = np.zeros(num_envs, dtype=bool)
        self._truncated = np.zeros(num_envs, dtype=bool)

    @property
    def num_envs(self) -> int:
        """How many sub-envs there are (the batch size)."""
        return self.batch_size[0]

    def set_seed(self, seed: int | None = None, static_seed: bool = False) -> int | None:
        """Seeds sub-env ``i`` with the ``i``-th seed of ``SerialEnv``'s chain; returns the next seed of the chain."""
        for env in self.envs:
            env.reset(seed=seed)  # what GymWrapper.set_seed does (its reset with seed=)
            if seed is not None and not static_seed:
                seed = seed_generator(seed)
        return seed

    def _set_seed(self, seed: int | None) -> None:  # set_seed is overridden: the chain is per sub-env
        self.set_seed(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs) -> TensorDictBase:
        if kwargs:
            raise TypeError(f"GymBatchEnv.reset takes no keyword arguments; got {sorted(kwargs)}.")
        reset = None
        if tensordict is not None and "_reset" in tensordict.keys():
            reset = tensordict["_reset"].reshape(self.num_envs, -1).any(-1).tolist()
        for i, env in enumerate(self.envs):
            if reset is None or reset[i]:
                self._obs[i], _ = env.reset()
        zeros = torch.zeros((self.num_envs, 1), dtype=torch.bool, device=self.device)
        return TensorDict._new_unsafe(
            {
                "observation": torch.tensor(self._obs, device=self.device),
                "done": zeros,
                "terminated": zeros.clone(),
                "truncated": zeros.clone(),
            },
            batch_size=self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        actions = tensordict["action"].detach().cpu().numpy().astype(self._action_dtype, copy=False)
        obs, reward, terminated, truncated = self._obs, self._reward, self._terminated, self._truncated
        for i, env in enumerate(self.envs):
            obs[i], reward[i], terminated[i], truncated[i], _ = env.step(actions[i])
        term = torch.tensor(terminated, device=self.device).unsqueeze(-1)
        trunc = torch.tensor(truncated, device=self.device).unsqueeze(-1)
        return TensorDict._new_unsafe(
            {
                "observation": torch.tensor(obs, device=self.device),
                "reward": torch.tensor(reward, dtype=self._reward_dtype, device=self.device).unsqueeze(-1),
                "done": term | trunc,
                "terminated": term,
                "truncated": trunc,
            },
            batch_size=self.batch_size,
        )

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self.envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)
