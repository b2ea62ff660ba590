"""The published trials of a control task as one batched TorchRL env, and the goal flag of its goal box."""

from __future__ import annotations

from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Binary, Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

from torchrl_multicalf.envs.cartpole_swing_up import (
    CartPoleSwingUpEnv,
    cartpole_swing_up_observation,
    cartpole_swing_up_reward,
    cartpole_swing_up_step,
)
from torchrl_multicalf.envs.goal_flag import GoalFlag
from torchrl_multicalf.experiments.control_tasks import ControlTask, trial_actions

__all__ = ["ControlTrialsEnv", "task_goal_flag"]


def task_goal_flag(task: ControlTask) -> GoalFlag:
    """The task's goal box as the public :class:`~torchrl_multicalf.envs.GoalFlag` (strictly inside the box, the
    test :func:`~torchrl_multicalf.experiments.control_trials.run_trials` scores the final observation with).

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_multicalf.experiments.control_tasks import TASKS
        >>> trials = ControlTrialsEnv(TASKS["pendulum"], seeds=[20260801])
        >>> env = TransformedEnv(trials, task_goal_flag(TASKS["pendulum"]))
        >>> env.reset()["in_goal"].tolist()
        [[False]]
    """
    if not isinstance(task, ControlTask):
        raise TypeError(f"task must be a ControlTask (e.g. TASKS['pendulum']); got {type(task).__name__}.")
    return GoalFlag(box=(task.goal_center, task.goal_half_widths))


class ControlTrialsEnv(EnvBase):
    r"""A control task's trials as one batched env: trial ``i`` starts from ``reset(seed=seeds[i])``.

    The batch holds one trial per entry, stepped exactly as
    :func:`~torchrl_multicalf.experiments.control_trials.run_trials` steps them: the cart-pole's trials
    on one ``[N, 4]`` float64 state through the env's own elementwise dynamics, other tasks on one
    Gymnasium env per trial. Observations are float32, rewards the float32 casts of the envs'
    rewards, so that a float32 sum of ``("next", "reward")`` step after step is a trial's published
    return. Every reset starts every trial again from its seed (a partial reset is refused: the trials
    run one episode each); ``truncated`` is set at the task's horizon, nothing terminates.

    Args:
        task (ControlTask): the task.

    Keyword Args:
        seeds (sequence of int, optional): the trials' reset seeds. Defaults to ``None`` (the task's
            published seeds).
        device (torch.device, optional): where the tensors live. Defaults to ``None`` (CPU).

    Examples:
        >>> from torchrl_multicalf.experiments.control_tasks import TASKS
        >>> env = ControlTrialsEnv(TASKS["cartpole"], seeds=[20260801, 20260803])
        >>> td = env.rollout(3, lambda td: td.set("action", torch.zeros(2, 1)))
        >>> td.batch_size, td["next", "truncated"].any().item()
        (torch.Size([2, 3]), False)
    """

    def __init__(
        self, task: ControlTask, *, seeds: Sequence[int] | None = None, device: torch.device | str | None = None
    ) -> None:
        if not isinstance(task, ControlTask):
            raise TypeError(f"task must be a ControlTask (e.g. TASKS['pendulum']); got {type(task).__name__}.")
        seeds = task.seeds if seeds is None else tuple(int(s) for s in seeds)
        if len(seeds) == 0:
            raise ValueError("seeds must hold at least one trial's seed; got an empty sequence.")
        super().__init__(batch_size=torch.Size([len(seeds)]), device=device)
        self.task = task
        self.seeds = seeds
        self._step_count = 0
        self._state: np.ndarray | None = None
        self._envs: list[gym.Env] = []
        if task.name == "cartpole":
            probe: gym.Env = CartPoleSwingUpEnv()
        else:
            self._envs = [gym.make(task.env_id) for _ in seeds]
            probe = self._envs[0]
        obs_space, act_space = probe.observation_space, probe.action_space
        if not isinstance(obs_space, gym.spaces.Box) or not isinstance(act_space, gym.spaces.Box):
            raise TypeError(f"{task.env_id} needs Box observation and action spaces; got {obs_space}, {act_space}.")
        n = len(seeds)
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

    def _tensor(self, array: np.ndarray) -> torch.Tensor:
        return torch.from_numpy(np.ascontiguousarray(array)).to(self.device)

    def _reset(self, tensordict: TensorDictBase | None, **kwargs) -> TensorDictBase:
        if tensordict is not None and "_reset" in tensordict.keys():
            mask = tensordict.get("_reset")
            if not bool(mask.all()):
                raise RuntimeError(
                    "ControlTrialsEnv resets all its trials together (each trial is one episode from its seed); "
                    "got a partial reset. Run one episode of the horizon (env.rollout(task.horizon, policy))."
                )
        self._step_count = 0
        if self.task.name == "cartpole":
            env = CartPoleSwingUpEnv()
            starts = []
            for seed in self.seeds:
                env.reset(seed=seed)
                starts.append(np.array(env.state, dtype=np.float64))
            self._state = np.stack(starts)
            observation = cartpole_swing_up_observation(self._state)
        else:
            observation = np.stack([e.reset(seed=s)[0] for e, s in zip(self._envs, self.seeds, strict=True)])
        return self._output(observation.astype(np.float32), reward=None)

    def _output(self, observation: np.ndarray, reward: np.ndarray | None) -> TensorDictBase:
        n = len(self.seeds)
        truncated = torch.full((n, 1), self._step_count >= self.task.horizon, dtype=torch.bool, device=self.device)
        out = TensorDict(
            observation=self._tensor(observation),
            done=truncated.clone(),
            terminated=torch.zeros_like(truncated),
            truncated=truncated,
            batch_size=self.batch_size,
            device=self.device,
        )
        if reward is not None:
            out.set("reward", self._tensor(reward.reshape(n, 1)))
        return out

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        n = len(self.seeds)
        action = trial_actions(tensordict.get("action"), n)
        if self._step_count >= self.task.horizon:
            raise RuntimeError(f"the trials ran their horizon of {self.task.horizon} steps; reset the env first.")
        if self.task.name == "cartpole":
            if self._state is None:
                raise RuntimeError("ControlTrialsEnv.step before reset.")
            self._state = cartpole_swing_up_step(self._state, action[:, 0])
            reward = cartpole_swing_up_reward(self._state).astype(np.float32)
            observation = cartpole_swing_up_observation(self._state)
        else:
            steps = [e.step(a) for e, a in zip(self._envs, action, strict=True)]
            reward = np.array([s[1] for s in steps], dtype=np.float64).astype(np.float32)
            observation = np.stack([s[0] for s in steps]).astype(np.float32)
        self._step_count += 1
        return self._output(observation, reward)

    def _set_seed(self, seed: int | None) -> None:
        """The trials carry their own seeds (``seeds``); an env seed changes nothing."""

    def close(self, *, raise_if_closed: bool = True) -> None:
        for env in self._envs:
            env.close()
        super().close(raise_if_closed=raise_if_closed)
