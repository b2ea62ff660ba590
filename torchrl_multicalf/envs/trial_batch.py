"""Seeded trials stepped together, one episode each, as the CALF line's published protocol runs them."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch

__all__ = ["TrialBatch", "trial_actions"]


def trial_actions(action: torch.Tensor | np.ndarray, n: int) -> np.ndarray:
    """A policy's actions for ``n`` trials as the envs take them: ``[n, action_dim]``, float64 when the policy gave
    float64 (the published precision of the cart-pole fallback's force), float32 otherwise.

    Examples:
        >>> trial_actions(torch.tensor([[2.3], [1.0]], dtype=torch.float64), 2).dtype
        dtype('float64')
        >>> trial_actions(torch.tensor([2.3, 1.0]), 2).tolist()
        [[2.299999952316284], [1.0]]
    """
    if isinstance(action, np.ndarray):
        action = torch.from_numpy(action)
    dtype = torch.float64 if action.dtype == torch.float64 else torch.float32
    return action.detach().to(dtype).cpu().numpy().reshape(n, -1)


class TrialBatch:
    r"""Trial ``i`` is one episode of ``gymnasium.make(env_id)`` from ``reset(seed=seeds[i])``, all stepped together.

    The one stepper of the published trials, used by :func:`~torchrl_multicalf.evaluation.run_trials` and by
    :class:`~torchrl_multicalf.envs.control_trials.ControlTrialsEnv`. Observations are float32 and rewards the
    float32 casts of the envs' rewards, so that a float32 sum step after step is a trial's published return. A trial
    ends at its first ``terminated or truncated`` (or at ``horizon``, if shorter than the env's own limit) and stays
    ended: it is not stepped again, its reward is 0 (a float32 sum is unchanged by it), its observation and flags stay
    those of its last step. The cart-pole swing-up's trials run on one ``[N, 4]`` float64 state through the env's own
    elementwise dynamics (:func:`~torchrl_multicalf.envs.cartpole_swing_up.cartpole_swing_up_step`), so that each
    trial is exactly its own env's episode; other envs run one Gymnasium env per trial.

    Args:
        env_id (str): a registered Gymnasium id.
        seeds (sequence of int): the trials' reset seeds.

    Keyword Args:
        horizon (int, optional): the most steps a trial runs. Defaults to ``None`` (the env's registered limit).

    Examples:
        >>> import torchrl_multicalf.envs as envs
        >>> trials = TrialBatch(envs.ROBOT_ID, [20260801, 20260802], horizon=3)
        >>> trials.reset().shape
        (2, 9)
        >>> for _ in range(4):
        ...     obs, reward, terminated, truncated = trials.step(np.zeros((2, 1), dtype=np.float32))
        >>> trials.lengths.tolist(), truncated.tolist(), reward.tolist()   # ended at the horizon, then held
        ([3, 3], [True, True], [0.0, 0.0])
    """

    def __init__(self, env_id: str, seeds: Sequence[int] | np.ndarray, *, horizon: int | None = None) -> None:
        import gymnasium as gym

        from torchrl_multicalf.envs import CARTPOLE_SWING_UP_ID

        if isinstance(seeds, int | str) or not isinstance(seeds, Sequence | np.ndarray):
            raise TypeError(f"seeds must be a sequence of int (one per trial); got {type(seeds).__name__}.")
        if len(seeds) == 0:
            raise ValueError("seeds must hold at least one trial's seed; got an empty sequence.")
        self.env_id = env_id
        self.seeds = tuple(int(s) for s in seeds)
        self._vectorized = env_id == CARTPOLE_SWING_UP_ID
        # the cart-pole's trials share one batched state: one env draws every start state; otherwise one env a trial
        self._envs: list[gym.Env] = [gym.make(env_id) for _ in self.seeds[: 1 if self._vectorized else None]]
        limit = self._envs[0].spec.max_episode_steps if self._envs[0].spec is not None else None
        if horizon is not None and (isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1):
            raise ValueError(f"horizon must be a positive int or None; got {horizon!r}.")
        if horizon is None and limit is None:
            raise ValueError(f"{env_id} has no registered step limit: give horizon=.")
        self.horizon: int = min(h for h in (horizon, limit) if h is not None)
        self.observation_space = self._envs[0].observation_space
        self.action_space = self._envs[0].action_space
        n = len(self.seeds)
        self.lengths = np.zeros(n, dtype=np.int64)
        self.ended = np.zeros(n, dtype=bool)
        self._state: np.ndarray | None = None
        self._observation: np.ndarray | None = None
        self._terminated = np.zeros(n, dtype=bool)
        self._truncated = np.zeros(n, dtype=bool)

    def __len__(self) -> int:
        return len(self.seeds)

    def reset(self) -> np.ndarray:
        """Start every trial again from its seed; returns the float32 observations ``[N, obs_dim]``."""
        self.lengths[:] = 0
        self.ended[:] = False
        self._terminated[:] = False
        self._truncated[:] = False
        if self._vectorized:
            from torchrl_multicalf.envs.cartpole_swing_up import cartpole_swing_up_observation

            starts = []
            for seed in self.seeds:
                self._envs[0].reset(seed=seed)
                starts.append(np.array(self._envs[0].unwrapped.state, dtype=np.float64))  # type: ignore[attr-defined]
            self._state = np.stack(starts)
            observation = cartpole_swing_up_observation(self._state)
        else:
            observation = np.stack([env.reset(seed=s)[0] for env, s in zip(self._envs, self.seeds, strict=True)])
        self._observation = observation.astype(np.float32)
        return self._observation.copy()

    def step(self, action: torch.Tensor | np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Step the trials still running with their rows of ``action`` (``[N, action_dim]``, converted by
        ``trial_actions``).

        Returns:
            ``(observation, reward, terminated, truncated)``: float32 ``[N, obs_dim]`` and ``[N]``, bool ``[N]`` and
            ``[N]``; an ended trial's reward is 0 and its observation and flags are those of its last step.
        """
        if self._observation is None:
            raise RuntimeError("TrialBatch.step before reset.")
        n = len(self.seeds)
        actions = trial_actions(action, n)
        reward = np.zeros(n, dtype=np.float32)
        active = np.flatnonzero(~self.ended)
        if self._vectorized:
            from torchrl_multicalf.envs.cartpole_swing_up import (
                cartpole_swing_up_observation,
                cartpole_swing_up_reward,
                cartpole_swing_up_step,
            )

            assert self._state is not None
            self._state[active] = cartpole_swing_up_step(self._state[active], actions[active, 0])
            reward[active] = cartpole_swing_up_reward(self._state[active]).astype(np.float32)
            self._observation[active] = cartpole_swing_up_observation(self._state[active])
        else:
            for i in active:
                obs, r, terminated, truncated, _ = self._envs[i].step(actions[i])
                reward[i] = np.float32(r)
                self._observation[i] = obs
                self._terminated[i] = terminated
                self._truncated[i] = truncated
        self.lengths[active] += 1
        self._truncated[active] |= self.lengths[active] >= self.horizon
        self.ended |= self._terminated | self._truncated
        return self._observation.copy(), reward, self._terminated.copy(), self._truncated.copy()

    @property
    def observation(self) -> np.ndarray:
        """The trials' current (or, once ended, last) float32 observations ``[N, obs_dim]``."""
        if self._observation is None:
            raise RuntimeError("TrialBatch.observation before reset.")
        return self._observation.copy()

    def close(self) -> None:
        """Close the trials' Gymnasium envs."""
        for env in self._envs:
            env.close()
