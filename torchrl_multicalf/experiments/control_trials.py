"""The published evaluation of a control task: every trial at once, float32 returns, goal reached or not."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_multicalf.envs.cartpole_swing_up import (
    CartPoleSwingUpEnv,
    cartpole_swing_up_observation,
    cartpole_swing_up_reward,
    cartpole_swing_up_step,
)
from torchrl_multicalf.envs.goal_flag import in_goal_box
from torchrl_multicalf.experiments.control_tasks import ControlTask, trial_actions

__all__ = ["TrialResults", "run_trials"]

Policy = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class TrialResults:
    """Per-trial outcomes, in trial order.

    Attributes:
        seeds (np.ndarray): the reset seed of each trial, ``[N]``.
        returns (np.ndarray): float32 sums of the float32 rewards, ``[N]``.
        goal (np.ndarray): whether the final observation is in the goal box, ``[N]`` bool.
        final_observation (np.ndarray): ``[N, obs_dim]`` float32.
    """

    seeds: np.ndarray
    returns: np.ndarray
    goal: np.ndarray
    final_observation: np.ndarray

    @property
    def mean_return(self) -> float:
        """The mean return (float64 mean of the float32 returns, as published)."""
        return float(self.returns.mean(dtype=np.float64))

    @property
    def ci95(self) -> float:
        r"""The published 95% half-width of the mean, :math:`1.96\,\sigma / \sqrt n` (population :math:`\sigma`)."""
        return float(1.96 * self.returns.astype(np.float64).std() / np.sqrt(self.returns.size))


def _as_policy(policy: TensorDictModuleBase | Policy) -> Policy:
    if isinstance(policy, TensorDictModuleBase):
        module = policy

        def act(observation: torch.Tensor) -> torch.Tensor:
            td = TensorDict(observation=observation, batch_size=observation.shape[:1])
            return module(td).get("action")

        return act
    if not callable(policy):
        raise TypeError(
            "policy must be a TensorDictModuleBase (reading 'observation', writing 'action') or a callable "
            f"from observations to actions; got {type(policy).__name__}."
        )
    return policy


def _actions(policy: Policy, observation: np.ndarray) -> np.ndarray:
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        action = policy(torch.from_numpy(observation))
    return trial_actions(action, observation.shape[0])


def _cartpole_trials(policy: Policy, seeds: Sequence[int], horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """All trials on one ``[N, 4]`` float64 state, stepped by the env's own elementwise dynamics."""
    env = CartPoleSwingUpEnv()
    starts = []
    for seed in seeds:
        env.reset(seed=int(seed))
        starts.append(np.array(env.state, dtype=np.float64))
    state = np.stack(starts)
    returns = np.zeros(len(seeds), dtype=np.float32)
    observation = cartpole_swing_up_observation(state)
    for _ in range(horizon):
        force = _actions(policy, observation)[:, 0]
        state = cartpole_swing_up_step(state, force)
        returns = returns + cartpole_swing_up_reward(state).astype(np.float32)
        observation = cartpole_swing_up_observation(state)
    return returns, observation


def _gym_trials(policy: Policy, env_id: str, seeds: Sequence[int], horizon: int) -> tuple[np.ndarray, np.ndarray]:
    """One Gymnasium env per trial, stepped together; the policy sees the batch of observations."""
    envs = [gym.make(env_id) for _ in seeds]
    observation = np.stack([env.reset(seed=int(seed))[0] for env, seed in zip(envs, seeds, strict=True)]).astype(
        np.float32
    )
    returns = np.zeros(len(seeds), dtype=np.float32)
    for t in range(horizon):
        action = _actions(policy, observation)
        steps = [env.step(a) for env, a in zip(envs, action, strict=True)]
        if any(s[2] or (s[3] and t < horizon - 1) for s in steps):
            raise RuntimeError(
                f"an episode of {env_id} ended at step {t + 1} of the horizon {horizon}: the control tasks' "
                "trials run the whole horizon (no termination, truncation at the horizon)."
            )
        returns = returns + np.array([s[1] for s in steps], dtype=np.float64).astype(np.float32)
        observation = np.stack([s[0] for s in steps]).astype(np.float32)
    for env in envs:
        env.close()
    return returns, observation


def run_trials(
    task: ControlTask, policy: TensorDictModuleBase | Policy, *, seeds: Sequence[int] | None = None
) -> TrialResults:
    r"""Run a policy on a task's trials as published: trial ``i`` from ``env.reset(seed=seeds[i])``, one episode each.

    Deterministic actions (``ExplorationType.DETERMINISTIC``, no gradients); the policy gets the
    float32 observations of all trials at once, ``[N, obs_dim]``. A trial's return is the float32
    sum, step after step, of its float32 rewards; the goal is reached when the final observation
    lies in the task's goal box. The cart-pole's trials run on one ``[N, 4]`` state through the env's
    own dynamics (:func:`~torchrl_multicalf.envs.cartpole_swing_up.cartpole_swing_up_step`, which is
    elementwise, so each trial is exactly its own env's episode); other tasks step one Gymnasium env
    per trial.

    Args:
        task (ControlTask): the task (env, horizon, seeds, goal box).
        policy (TensorDictModuleBase or callable): reads ``"observation"`` and writes ``"action"``,
            or maps an observation tensor to an action tensor.

    Keyword Args:
        seeds (sequence of int, optional): the trials' reset seeds. Defaults to ``None`` (the task's
            published seeds).

    Examples:
        >>> from torchrl_multicalf.controllers import CartPoleSwingUpController
        >>> from torchrl_multicalf.experiments.control_tasks import TASKS
        >>> ctrl = CartPoleSwingUpController(action_dtype=torch.float64)   # the published precision
        >>> out = run_trials(TASKS["cartpole"], ctrl, seeds=[20260801, 20260803])
        >>> out.returns.tolist(), out.goal.tolist()   # published: -706.89679, -323.31802
        ([-706.8967895507812, -323.3180236816406], [True, True])
    """
    act = _as_policy(policy)
    seeds = task.seeds if seeds is None else tuple(int(s) for s in seeds)
    if len(seeds) == 0:
        raise ValueError("seeds must hold at least one trial's seed; got an empty sequence.")
    if task.name == "cartpole":
        returns, final = _cartpole_trials(act, seeds, task.horizon)
    else:
        returns, final = _gym_trials(act, task.env_id, seeds, task.horizon)
    goal = in_goal_box(torch.from_numpy(final), task.goal_center, task.goal_half_widths)[..., 0].numpy()
    return TrialResults(np.asarray(seeds), returns, goal, final)
