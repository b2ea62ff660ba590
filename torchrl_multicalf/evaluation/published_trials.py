"""The published accounting of the CALF line's trials: seeded episodes, masked float32 returns, the goal reached."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_multicalf.envs.goal_flag import in_goal_box
from torchrl_multicalf.envs.trial_batch import TrialBatch
from torchrl_multicalf.evaluation.stats import published_half_width

__all__ = ["TrialOutcome", "run_trials"]

Policy = Callable[[torch.Tensor], torch.Tensor]
GoalTest = Callable[[np.ndarray], "np.ndarray | bool"]


@dataclass
class TrialOutcome:
    """Per-trial results, in trial order.

    Attributes:
        seeds (np.ndarray): each trial's reset seed, ``[N]``.
        returns (np.ndarray): float32 sums of the float32 rewards up to each trial's end, ``[N]``.
        lengths (np.ndarray): steps until ``terminated or truncated``, ``[N]``.
        goal (np.ndarray): the goal reached (the last step's observation in the goal set), ``[N]`` bool.
        final_observation (np.ndarray): each trial's last observation, ``[N, obs_dim]`` float32 (``None`` when not
            recorded).
    """

    seeds: np.ndarray
    returns: np.ndarray
    lengths: np.ndarray
    goal: np.ndarray
    final_observation: np.ndarray | None = None

    @property
    def mean_return(self) -> float:
        """The float64 mean of the float32 returns, as published."""
        return float(self.returns.mean(dtype=np.float64))

    @property
    def ci95(self) -> float:
        r"""The published half-width :math:`1.96\,\sigma/\sqrt n` (population :math:`\sigma`)."""
        return published_half_width(self.returns)

    @property
    def goal_rate(self) -> float:
        """The fraction of trials that reached the goal."""
        return float(self.goal.mean())


def _as_policy(policy: TensorDictModuleBase | Policy) -> Policy:
    if isinstance(policy, TensorDictModuleBase):
        module = policy

        def act(observation: torch.Tensor) -> torch.Tensor:
            return module(TensorDict(observation=observation, batch_size=observation.shape[:1])).get("action")

        return act
    if not callable(policy):
        raise TypeError(
            "policy must be a TensorDictModuleBase (reading 'observation', writing 'action') or a callable "
            f"from observations to actions; got {type(policy).__name__}."
        )
    return policy


def _goal_test(in_goal: GoalTest | tuple[Sequence[float], Sequence[float]]) -> Callable[[np.ndarray], np.ndarray]:
    if isinstance(in_goal, tuple):
        center, half_widths = in_goal

        def box(observation: np.ndarray) -> np.ndarray:
            return in_goal_box(torch.from_numpy(observation), center, half_widths)[..., 0].numpy()

        return box
    if not callable(in_goal):
        raise TypeError(
            "in_goal must be a callable (an observation [obs_dim] to whether it lies in the goal set) or a box "
            f"(center, half_widths); got {type(in_goal).__name__}."
        )
    return lambda observation: np.array([bool(in_goal(o)) for o in observation], dtype=bool)


def run_trials(
    env_id: str,
    policy: TensorDictModuleBase | Policy,
    seeds: Sequence[int],
    *,
    in_goal: GoalTest | tuple[Sequence[float], Sequence[float]],
    horizon: int | None = None,
) -> TrialOutcome:
    """Trial ``i`` is one episode of ``gymnasium.make(env_id)`` from ``reset(seed=seeds[i])``, all stepped together.

    Deterministic actions (``ExplorationType.DETERMINISTIC``, no gradients), the policy reading the float32
    observations of the trials still running, ``[n, obs_dim]``. The published accounting: a trial's float32
    rewards are summed step after step in float32 and masked after its first ``terminated or truncated``; the
    goal is reached when that last step's observation lies in the goal set, which covers both a terminal goal event
    and a final state inside the set. The trials are stepped by :class:`~torchrl_multicalf.envs.TrialBatch` (one
    Gymnasium env per trial; the cart-pole swing-up's on one batched state through its own dynamics). A policy that
    keeps state across steps (a :class:`~torchrl_multicalf.MultiCALFModule`) needs a TorchRL env: use
    :class:`~torchrl_multicalf.envs.ControlTrialsEnv`, stepped by the same code.

    Args:
        env_id (str): a registered Gymnasium id (its ``TimeLimit`` is the horizon).
        policy (TensorDictModuleBase or callable): reads ``"observation"`` and writes ``"action"``, or maps an
            observation tensor ``[n, obs_dim]`` to actions ``[n, action_dim]``.
        seeds (sequence of int): the trials' reset seeds.

    Keyword Args:
        in_goal (callable or tuple): an observation ``[obs_dim]`` to whether it lies in the goal set, or a goal box
            ``(center, half_widths)`` (strictly inside, :func:`~torchrl_multicalf.envs.in_goal_box`).
        horizon (int, optional): stop every trial after this many steps (its return is then partial and ``lengths``
            says so). Defaults to ``None`` (each episode's own end).

    Examples:
        >>> import torchrl_multicalf.envs as envs
        >>> from torchrl_multicalf.controllers import CartPoleSwingUpController, TreasureCollectingRobotController
        >>> from torchrl_multicalf.envs.treasure_collecting_robot import TreasureCollectingRobotEnv
        >>> out = run_trials(envs.ROBOT_ID, TreasureCollectingRobotController(), [20260801, 20260802],
        ...                  in_goal=TreasureCollectingRobotEnv.in_goal)
        >>> out.returns.tolist(), out.lengths.tolist(), out.goal.tolist()   # the published first two trials
        ([-58.18675994873047, 40.618263244628906], [103, 90], [True, True])
        >>> box = ((0.0, 0.0, 1.0, 0.0, 0.0), (0.3, 0.3, 0.05, 0.05, 0.05))
        >>> ctrl = CartPoleSwingUpController(action_dtype=torch.float64)   # the published precision
        >>> out = run_trials(envs.CARTPOLE_SWING_UP_ID, ctrl, [20260801, 20260803], in_goal=box)
        >>> out.returns.tolist(), out.goal.tolist()   # published: -706.89679, -323.31802
        ([-706.8967895507812, -323.3180236816406], [True, True])
    """
    import torchrl_multicalf.envs  # noqa: F401  (registers the ids)

    act = _as_policy(policy)
    goal_test = _goal_test(in_goal)
    trials = TrialBatch(env_id, seeds, horizon=horizon)
    n = len(trials)
    observation = trials.reset()
    returns = np.zeros(n, dtype=np.float32)
    try:
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            while not trials.ended.all():
                idx = np.flatnonzero(~trials.ended)
                action = act(torch.from_numpy(observation[idx]))
                rows = action.detach().cpu().numpy().reshape(idx.size, -1)
                full = np.zeros((n, rows.shape[1]), dtype=rows.dtype)
                full[idx] = rows
                observation, reward, _, _ = trials.step(full)
                returns = returns + reward
    finally:
        trials.close()
    return TrialOutcome(np.asarray(trials.seeds), returns, trials.lengths.copy(), goal_test(observation), observation)
