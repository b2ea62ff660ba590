"""The published trials of a control task as one batched TorchRL env."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_multicalf.envs.trial_batch import TrialBatch

__all__ = ["ControlTrialsEnv"]


class ControlTrialsEnv(EnvBase):
    r"""Seeded trials as one batched env: trial ``i`` is one episode from ``reset(seed=seeds[i])``.

    The batch holds one trial per entry, stepped by :class:`~torchrl_multicalf.envs.TrialBatch`, the code
    :func:`~torchrl_multicalf.evaluation.run_trials` steps them with. Observations are float32, rewards the float32
    casts of the envs' rewards, so that a float32 sum of ``("next", "reward")`` step after step is a trial's
    published return. ``terminated`` and ``truncated`` are the trials' own (``truncated`` at the horizon). A trial
    that ended stays ended, as the published accounting masks it: a reset with a ``"_reset"`` mask (TorchRL's
    automatic reset of the trials done) does not restart them but gives back their last observation, and their
    later steps give reward 0, the same observation and ``done`` again; ``env.reset()`` starts every trial anew.

    Args:
        env_id (str): a registered Gymnasium id.

    Keyword Args:
        seeds (sequence of int): the trials' reset seeds.
        horizon (int, optional): the most steps a trial runs. Defaults to ``None`` (the env's registered limit).
        device (torch.device, optional): where the tensors live. Defaults to ``None`` (CPU).

    Examples:
        >>> import torchrl_multicalf.envs as envs
        >>> env = ControlTrialsEnv(envs.CARTPOLE_SWING_UP_ID, seeds=[20260801, 20260803])
        >>> td = env.rollout(3, lambda td: td.set("action", torch.zeros(2, 1)))
        >>> td.batch_size, td["next", "truncated"].any().item()
        (torch.Size([2, 3]), False)
        >>> env = ControlTrialsEnv(envs.ROBOT_ID, seeds=[20260801], horizon=2)
        >>> td = env.rollout(4, lambda td: td.set("action", torch.zeros(1, 1)), break_when_any_done=False)
        >>> td["next", "done"][0, :, 0].tolist(), td["next", "reward"][0, 2:, 0].tolist(), env.lengths.tolist()
        ([False, True, True, True], [0.0, 0.0], [2])
    """

    def __init__(
        self,
        env_id: str,
        *,
        seeds: Sequence[int],
        horizon: int | None = None,
        device: torch.device | str | None = None,
    ) -> None:
        if not isinstance(env_id, str):
            raise TypeError(f"env_id must be a registered Gymnasium id (str); got {type(env_id).__name__}.")
        trials = TrialBatch(env_id, seeds, horizon=horizon)
        super().__init__(batch_size=torch.Size([len(trials)]), device=device)
        self.trials = trials
        obs_space, act_space = trials.observation_space, trials.action_space
        if not isinstance(obs_space, gym.spaces.Box) or not isinstance(act_space, gym.spaces.Box):
            raise TypeError(f"{env_id} needs Box observation and action spaces; got {obs_space}, {act_space}.")
        n = len(trials)
        self.observation_spec = Composite(
            observation=Unbounded(shape=(n, *obs_space.shape), dtype=torch.float32, device=self.device),
            shape=(n,),
            device=self.device,
        )
        self.action_spec = Bounded(
            low=torch.as_tensor(act_space.low, dtype=torch.float32).expand(n, *act_space.shape),
            high=torch.as_tensor(act_space.high, dtype=torch.float32).expand(n, *act_space.shape),
            shape=(n, *act_space.shape),
            dtype=torch.float32,
            device=self.device,
        )
        self.reward_spec = Unbounded(shape=(n, 1), dtype=torch.float32, device=self.device)
        flag = Binary(n=1, shape=(n, 1), dtype=torch.bool, device=self.device)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=(n,), device=self.device
        )

    @property
    def seeds(self) -> tuple[int, ...]:
        """The trials' reset seeds."""
        return self.trials.seeds

    @property
    def lengths(self) -> np.ndarray:
        """Each trial's steps so far (its episode's length once it ended), ``[N]``."""
        return self.trials.lengths.copy()

    def _tensor(self, array: np.ndarray, shape: tuple[int, ...]) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array).reshape(shape)).to(self.device)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys():  # TorchRL's reset of the trials done
            mask = tensordict.get("_reset").reshape(-1).cpu().numpy()
            if not self.trials.ended[mask].all():
                raise RuntimeError(
                    "ControlTrialsEnv runs one episode per trial: a '_reset' mask may name only trials that ended "
                    f"(ended: {self.trials.ended.tolist()}, reset: {mask.tolist()}); call env.reset() to start all."
                )
            observation = self.trials.observation
        else:
            observation = self.trials.reset()
        n = len(self.trials)
        done = torch.zeros((n, 1), dtype=torch.bool, device=self.device)
        return TensorDict(
            observation=self._tensor(observation, observation.shape),
            done=done,
            terminated=done.clone(),
            truncated=done.clone(),
            batch_size=self.batch_size,
            device=self.device,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        observation, reward, terminated, truncated = self.trials.step(tensordict.get("action"))
        n = len(self.trials)
        terminated_t = self._tensor(terminated, (n, 1))
        truncated_t = self._tensor(truncated, (n, 1))
        return TensorDict(
            observation=self._tensor(observation, observation.shape),
            reward=self._tensor(reward, (n, 1)),
            done=terminated_t | truncated_t,
            terminated=terminated_t,
            truncated=truncated_t,
            batch_size=self.batch_size,
            device=self.device,
        )

    def _set_seed(self, seed: int | None) -> None:
        """The trials carry their own seeds (``seeds``); an env seed changes nothing."""

    def close(self, *, raise_if_closed: bool = True) -> None:
        self.trials.close()
        super().close(raise_if_closed=raise_if_closed)
