"""The published accounting of the CALF line's trials: seeded episodes, masked float32 returns, the goal reached."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

__all__ = ["TrialOutcome", "run_published_trials"]


@dataclass
class TrialOutcome:
    """Per-trial results, in trial order.

    Attributes:
        seeds (np.ndarray): each trial's reset seed, ``[N]``.
        returns (np.ndarray): float32 sums of the float32 rewards up to each trial's end, ``[N]``.
        lengths (np.ndarray): steps until ``terminated or truncated``, ``[N]``.
        goal (np.ndarray): the goal reached (a terminal step in the goal set, or the final observation in it), ``[N]``.
    """

    seeds: np.ndarray
    returns: np.ndarray
    lengths: np.ndarray
    goal: np.ndarray

    @property
    def mean_return(self) -> float:
        """The float64 mean of the float32 returns, as published."""
        return float(self.returns.mean(dtype=np.float64))

    @property
    def ci95(self) -> float:
        r"""The published half-width :math:`1.96\,\sigma/\sqrt n` (population :math:`\sigma`)."""
        return float(1.96 * self.returns.astype(np.float64).std() / np.sqrt(self.returns.size))

    @property
    def goal_rate(self) -> float:
        """The fraction of trials that reached the goal."""
        return float(self.goal.mean())


def run_published_trials(
    env_id: str,
    policy: TensorDictModuleBase,
    seeds: Sequence[int],
    in_goal: Callable[[np.ndarray], np.ndarray | bool],
    *,
    max_steps: int | None = None,
) -> TrialOutcome:
    """Trial ``i`` is one episode of ``gymnasium.make(env_id)`` from ``reset(seed=seeds[i])``, all stepped together.

    Deterministic actions (``ExplorationType.DETERMINISTIC``, no gradients), the policy reading the float32
    observations of the trials still running, ``[n, obs_dim]``. The published accounting: a trial's float32
    rewards are summed step after step in float32 and masked after its first ``terminated or truncated``; the
    goal is reached when that last step's observation lies in the goal set (``in_goal``), which covers both a
    terminal goal event and a final state inside the set. A policy that keeps state across steps (a
    :class:`~torchrl_multicalf.MultiCALFModule`) is not supported here: use a TorchRL env for it.

    Args:
        env_id (str): a registered Gymnasium id (its ``TimeLimit`` is the horizon).
        policy (TensorDictModuleBase): reads ``"observation"``, writes ``"action"``.
        seeds (sequence of int): the trials' reset seeds.
        in_goal (callable): an observation ``[obs_dim]`` to whether it lies in the goal set.

    Keyword Args:
        max_steps (int, optional): stop after this many steps even if a trial is running (its return is then
            partial and ``lengths`` says so). Defaults to ``None`` (each episode's own end).

    Examples:
        >>> import torchrl_multicalf.envs as envs
        >>> from torchrl_multicalf.controllers import TreasureCollectingRobotController
        >>> from torchrl_multicalf.envs.treasure_collecting_robot import TreasureCollectingRobotEnv
        >>> out = run_published_trials(envs.ROBOT_ID, TreasureCollectingRobotController(), [20260801, 20260802],
        ...                            TreasureCollectingRobotEnv.in_goal)
        >>> out.returns.tolist(), out.lengths.tolist(), out.goal.tolist()   # the published first two trials
        ([-58.18675994873047, 40.618263244628906], [103, 90], [True, True])
    """
    import gymnasium as gym

    import torchrl_multicalf.envs  # noqa: F401  (registers the ids)

    if len(seeds) == 0:
        raise ValueError("seeds must hold at least one trial's seed; got an empty sequence.")
    envs = [gym.make(env_id) for _ in seeds]
    observation = np.stack([env.reset(seed=int(seed))[0] for env, seed in zip(envs, seeds, strict=True)])
    observation = observation.astype(np.float32)
    n = len(seeds)
    returns = np.zeros(n, dtype=np.float32)
    lengths = np.zeros(n, dtype=np.int64)
    goal = np.zeros(n, dtype=bool)
    active = np.ones(n, dtype=bool)
    steps = 0
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        while active.any() and (max_steps is None or steps < max_steps):
            idx = np.flatnonzero(active)
            td = TensorDict(observation=torch.from_numpy(observation[idx]), batch_size=[idx.size])
            action = policy(td).get("action").detach().cpu().numpy()
            for j, i in enumerate(idx):
                obs, reward, terminated, truncated, _ = envs[i].step(action[j])
                returns[i] = np.float32(returns[i] + np.float32(reward))
                lengths[i] += 1
                observation[i] = obs
                if terminated or truncated:
                    active[i] = False
                    goal[i] = bool(in_goal(obs))
            steps += 1
    for i in np.flatnonzero(active):  # cut off by max_steps: the final observation decides
        goal[i] = bool(in_goal(observation[i]))
    for env in envs:
        env.close()
    return TrialOutcome(np.asarray(seeds), returns, lengths, goal)
