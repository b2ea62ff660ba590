"""The CALF line's control tasks as published: envs, trial seeds, base-policy training and stages."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Literal

import numpy as np

from torchrl_multicalf.envs import CARTPOLE_SWING_UP_ID, GoalFlag
from torchrl_multicalf.evaluation import TrialOutcome, run_trials

if TYPE_CHECKING:
    import gymnasium as gym

__all__ = ["TASKS", "ControlTask", "LinearSchedule", "make_base_ppo", "run_task_trials", "task_goal_flag"]

TaskName = Literal["pendulum", "cartpole"]
Stage = Literal["Low", "Mid", "High"]


@dataclass(frozen=True)
class ControlTask:
    """One published control task: its env, evaluation seeds, the base's PPO run and the stages taken from it.

    Args:
        name (str): ``"pendulum"`` or ``"cartpole"``.
        env_id (str): the Gymnasium id.
        horizon (int): steps per trial (the env's registered limit).
        seed_blocks (tuple of (int, int)): ``(first seed, count)`` blocks; trial ``i`` of a block is
            ``env.reset(seed=first + i)``.
        train_seed (int): the PPO run's seed.
        total_timesteps (int): the PPO run's length.
        final_learning_rate (float or None): with a value, the learning rate falls linearly from
            ``1e-3`` to it over the run; ``None`` keeps ``1e-3``.
        stage_returns (dict): the published 100-trial mean base return of each stage (``main_results.csv``).
        stage_frames (dict): the published frame count of each stage's snapshot.
        goal_center (tuple of float): the centre of the goal box on the observation.
        goal_half_widths (tuple of float): its half-widths (a trial reaches the goal when its final
            observation lies strictly inside).
        ppo_kwargs (dict): the published PPO settings besides the learning rate and seed. Defaults to
            ``use_sde=True``, ``sde_sample_freq=4``, ``gamma=0.98``, ``n_steps=2048`` (SB3's defaults otherwise).

    Examples:
        >>> TASKS["pendulum"].seeds[:2], TASKS["pendulum"].seeds[30], len(TASKS["pendulum"].seeds)
        ((20260801, 20260802), 20260831, 100)
        >>> TASKS["cartpole"].env_id, TASKS["cartpole"].stage_frames["Mid"]
        ('torchrl_multicalf/CartPoleSwingUp-v0', 285000)
    """

    name: TaskName
    env_id: str
    horizon: int
    seed_blocks: tuple[tuple[int, int], ...]
    train_seed: int
    total_timesteps: int
    final_learning_rate: float | None
    stage_returns: dict[Stage, float]
    stage_frames: dict[Stage, int]
    goal_center: tuple[float, ...]
    goal_half_widths: tuple[float, ...]
    ppo_kwargs: dict[str, Any] = field(
        default_factory=lambda: {"use_sde": True, "sde_sample_freq": 4, "gamma": 0.98, "n_steps": 2048}
    )

    @property
    def seeds(self) -> tuple[int, ...]:
        """The reset seed of every trial, in trial order."""
        return tuple(first + i for first, count in self.seed_blocks for i in range(count))


#: The published settings (aidagroup/calf-wrapper's table and trial files; see ``docs/results/control_tasks.md``).
TASKS: dict[str, ControlTask] = {
    "pendulum": ControlTask(
        name="pendulum",
        env_id="Pendulum-v1",
        horizon=200,
        seed_blocks=((20260801, 30), (20260831, 70)),
        train_seed=6,
        total_timesteps=102_000,
        final_learning_rate=None,
        stage_returns={"Low": -1096.2044830322266, "Mid": -703.0475134277344, "High": -341.0491300097853},
        stage_frames={"Low": 9_000, "Mid": 33_000, "High": 96_000},
        goal_center=(1.0, 0.0, 0.0),
        goal_half_widths=(0.05, 0.05, 0.3),
    ),
    "cartpole": ControlTask(
        name="cartpole",
        env_id=CARTPOLE_SWING_UP_ID,
        horizon=1000,
        seed_blocks=((20260801, 100),),
        train_seed=45,
        total_timesteps=600_000,
        final_learning_rate=1e-5,
        stage_returns={"Low": -1156.1706005859376, "Mid": -883.546506228447, "High": -625.1035838985443},
        stage_frames={"Low": 159_000, "Mid": 285_000, "High": 390_000},
        goal_center=(0.0, 0.0, 1.0, 0.0, 0.0),
        goal_half_widths=(0.3, 0.3, 0.05, 0.05, 0.05),
    ),
}


@dataclass(frozen=True)
class LinearSchedule:
    """SB3 learning-rate schedule from ``start`` (progress remaining 1) to ``end`` (progress remaining 0).

    A module-level class, so a saved model pickles it by reference (a closure would be pickled by
    value, with the path of the file that defined it).

    Examples:
        >>> lr = LinearSchedule(1e-3, 1e-5)
        >>> lr(1.0), lr(0.0), round(lr(0.5), 9)
        (0.001, 1e-05, 0.000505)
    """

    start: float
    end: float

    def __call__(self, progress_remaining: float) -> float:
        return self.end + progress_remaining * (self.start - self.end)


def make_base_ppo(task: ControlTask, env: gym.Env, **kwargs: Any) -> Any:
    """Stable-Baselines3 PPO configured as the published base: ``MlpPolicy``, gSDE, gamma 0.98, one env.

    Args:
        task (ControlTask): the task (seed, learning-rate schedule).
        env (gymnasium.Env): the training env.

    Keyword Args:
        **kwargs: passed on to ``PPO`` (e.g. ``verbose``, ``device``).

    Examples:
        >>> import gymnasium as gym
        >>> model = make_base_ppo(TASKS["cartpole"], gym.make(TASKS["cartpole"].env_id), device="cpu")
        >>> model.n_steps, model.gamma, model.use_sde, model.sde_sample_freq, model.seed
        (2048, 0.98, True, 4, 45)
        >>> model.lr_schedule(1.0), model.lr_schedule(0.0)
        (0.001, 1e-05)
    """
    from stable_baselines3 import PPO

    lr: float | LinearSchedule = 1e-3
    if task.final_learning_rate is not None:
        lr = LinearSchedule(1e-3, task.final_learning_rate)
    return PPO("MlpPolicy", env, learning_rate=lr, seed=task.train_seed, **task.ppo_kwargs, **kwargs)


def task_goal_flag(task: ControlTask) -> GoalFlag:
    """The task's goal box as the public :class:`~torchrl_multicalf.envs.GoalFlag` (strictly inside the box, the
    test :func:`run_task_trials` scores the final observation with).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_multicalf.envs import ControlTrialsEnv
        >>> trials = ControlTrialsEnv(TASKS["pendulum"].env_id, seeds=[20260801])
        >>> env = TransformedEnv(trials, task_goal_flag(TASKS["pendulum"]))
        >>> env.reset()["in_goal"].tolist()
        [[False]]
    """
    if not isinstance(task, ControlTask):
        raise TypeError(f"task must be a ControlTask (e.g. TASKS['pendulum']); got {type(task).__name__}.")
    return GoalFlag(box=(task.goal_center, task.goal_half_widths))


def run_task_trials(task: ControlTask, policy: Any, *, seeds: Sequence[int] | None = None) -> TrialOutcome:
    """A task's published evaluation (:func:`~torchrl_multicalf.evaluation.run_trials` on its env, seeds and goal
    box), which runs every trial the whole horizon: an episode that ends sooner is an error, not a short trial.

    Args:
        task (ControlTask): the task.
        policy (TensorDictModuleBase or callable): as :func:`~torchrl_multicalf.evaluation.run_trials` takes it.

    Keyword Args:
        seeds (sequence of int, optional): the trials' reset seeds. Defaults to ``None`` (the task's published seeds).

    Examples:
        >>> import torch
        >>> from torchrl_multicalf.controllers import CartPoleSwingUpController
        >>> ctrl = CartPoleSwingUpController(action_dtype=torch.float64)   # the published precision
        >>> out = run_task_trials(TASKS["cartpole"], ctrl, seeds=[20260801, 20260803])
        >>> out.returns.tolist(), out.goal.tolist()   # published: -706.89679, -323.31802
        ([-706.8967895507812, -323.3180236816406], [True, True])
    """
    if not isinstance(task, ControlTask):
        raise TypeError(f"task must be a ControlTask (e.g. TASKS['pendulum']); got {type(task).__name__}.")
    out = run_trials(
        task.env_id,
        policy,
        task.seeds if seeds is None else seeds,
        in_goal=(task.goal_center, task.goal_half_widths),
        horizon=task.horizon,
    )
    short = np.flatnonzero(out.lengths < task.horizon)
    if short.size:
        raise RuntimeError(
            f"an episode of {task.env_id} ended at step {int(out.lengths[short[0]])} of the horizon {task.horizon}: "
            "the control tasks' trials run the whole horizon (no termination, truncation at the horizon)."
        )
    return out
