"""Environment factories shared by training, evaluation and the Multi-CALF examples."""

from __future__ import annotations

import functools
import multiprocessing
import signal
import warnings
from collections.abc import Sequence
from typing import Literal

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs import (
    DoubleToFloat,
    EnvBase,
    GymEnv,
    GymWrapper,
    InitTracker,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    Transform,
    TransformedEnv,
)

from torchrl_multicalf.envs.gym_batch_env import GymBatchEnv

__all__ = ["BOOKKEEPING_KEYS", "make_gym_env"]

#: The entries the standard transforms write (at the root and under ``"next"``), which ``bookkeeping=False`` omits.
BOOKKEEPING_KEYS: tuple[str, ...] = ("step_count", "is_init", "episode_reward")

BatchMode = Literal["serial", "parallel", "vector"]


def _with_simulator_state(env: EnvBase) -> EnvBase:
    """``env`` with :class:`~torchrl_multicalf.envs.simulator_state.SimulatorState` on it (MuJoCo envs only)."""
    from torchrl_multicalf.envs.simulator_state import SimulatorState

    return TransformedEnv(env, SimulatorState())


def _single_gym_env(
    env_name: str, device: torch.device | str | None, gym_kwargs: dict, simulator_state: bool = False
) -> EnvBase:
    env = GymEnv(env_name, device=device, **gym_kwargs)
    return _with_simulator_state(env) if simulator_state else env


def _lean_gym_env(
    env_name: str, device: torch.device | str | None, gym_kwargs: dict, simulator_state: bool = False
) -> EnvBase:
    """``GymWrapper`` of ``gymnasium.make(env_name, **gym_kwargs)``, float64 boxes cast to float32 in Gymnasium."""
    raw = gym.make(env_name, **gym_kwargs)
    space = raw.observation_space
    if isinstance(space, gym.spaces.Box) and space.dtype == np.float64:
        with warnings.catch_warnings():  # Gymnasium warns that the infinite float64 bounds lose precision
            warnings.filterwarnings("ignore", message=".*precision lowered by casting to float32")
            raw = gym.wrappers.DtypeObservation(raw, np.float32)
    env = GymWrapper(raw, device=device)
    return _with_simulator_state(env) if simulator_state else env


def _in_worker(make_one: functools.partial) -> EnvBase:
    """A ``ParallelEnv`` worker's env, built with SIGINT ignored in that worker process.

    A terminal's Ctrl-C reaches the whole process group: the workers would die on it at once, and the
    parent, which handles the interrupt itself (a training script writes its checkpoint first), would find
    them dead at its next step. The parent process itself is left alone (``ParallelEnv`` may build one env
    there for its specs).
    """
    if multiprocessing.parent_process() is not None:
        signal.signal(signal.SIGINT, signal.SIG_IGN)
    return make_one()


def _lean_time_limit(env_name: str, max_episode_steps: int | None, gym_kwargs: dict) -> dict:
    """``gym_kwargs`` with the horizon ``StepCounter(max_episode_steps)`` on Gymnasium's own limit would give."""
    registered = gym_kwargs.get("max_episode_steps", gym.spec(env_name).max_episode_steps)
    limits = [n for n in (registered, max_episode_steps) if n is not None]
    return {**gym_kwargs, "max_episode_steps": min(limits)} if limits else dict(gym_kwargs)


def _double_to_float(base: EnvBase, simulator_state: bool) -> DoubleToFloat:
    """``DoubleToFloat()``; with ``simulator_state``, one that casts every float64 observation but the state."""
    if not simulator_state:
        return DoubleToFloat()
    from torchrl_multicalf.envs.simulator_state import SIMULATOR_STATE_KEY

    keys = [
        key
        for key, spec in base.observation_spec.items(True, True)
        if spec.dtype == torch.float64 and key != SIMULATOR_STATE_KEY
    ]
    return DoubleToFloat(in_keys=keys)


def make_gym_env(
    env_name: str,
    *,
    num_envs: int = 1,
    batch_mode: BatchMode = "serial",
    max_episode_steps: int | None = 1000,
    seed: int | None = None,
    extra_transforms: Sequence[Transform] = (),
    gym_kwargs: dict | None = None,
    device: torch.device | str | None = None,
    bookkeeping: bool = True,
    simulator_state: bool = False,
) -> EnvBase:
    """Builds a (batched) Gymnasium env with the project's standard transforms.

    The transforms are, in order: ``DoubleToFloat`` (MuJoCo observations are float64),
    ``StepCounter(max_steps=max_episode_steps)``, ``InitTracker`` (Multi-CALF and the
    primers need ``is_init``), ``RewardSum`` (``episode_reward``), then ``extra_transforms``.

    With ``bookkeeping=False`` none of the four runs: the float32 cast happens inside Gymnasium
    (``gymnasium.wrappers.DtypeObservation``) and the horizon is Gymnasium's ``TimeLimit``, set to
    what ``StepCounter`` would have cut at (the smaller of ``max_episode_steps`` and the env's own
    limit). Observations, rewards and done flags are the same tensors as with the transforms; the
    env writes no ``step_count``, ``is_init`` or ``episode_reward``. That is the training
    collectors' env: the four transforms cost about 200 us of a 430 us Hopper-v5 step here
    (``benchmarks/bench_env_step.py``), and the scripts count episodes from the batch instead
    (:class:`~torchrl_multicalf.training.episode_tracker.EpisodeTracker`). A Multi-CALF policy
    needs ``is_init``: keep the default for it. With no ``extra_transforms`` either, the env comes back
    unwrapped (a ``TransformedEnv`` without transforms still costs about 57 us a step).

    Args:
        env_name (str): a Gymnasium id, e.g. ``"Hopper-v5"``.

    Keyword Args:
        num_envs (int): number of sub-envs. ``1`` gives an unbatched env. Defaults to ``1``.
        batch_mode (str): ``"serial"`` (:class:`~torchrl.envs.SerialEnv` of ``GymEnv``), ``"parallel"``
            (:class:`~torchrl.envs.ParallelEnv`, one process per sub-env) or ``"vector"``
            (:class:`~torchrl_multicalf.envs.gym_batch_env.GymBatchEnv`: the sub-envs stepped in one loop of this
            process under one TorchRL env, equal to ``"serial"`` bit for bit and about 2.2x faster on Hopper-v5 at
            30 envs, ``benchmarks/bench_evaluate.py``; with the standard transforms and without
            ``simulator_state`` only). Defaults to ``"serial"``.
        max_episode_steps (int or None): truncation horizon enforced by ``StepCounter`` (by
            Gymnasium's ``TimeLimit`` with ``bookkeeping=False``). Defaults to ``1000``.
        seed (int or None): seed passed to ``env.set_seed``. Defaults to ``None`` (unseeded).
        extra_transforms (sequence of Transform): appended after the standard ones.
            Defaults to ``()``.
        gym_kwargs (dict, optional): passed to ``gymnasium.make`` (e.g. ``{"max_episode_steps": 400}``
            to lift Gymnasium's own time limit). Defaults to ``None``.
        device (torch.device, optional): env device. Defaults to ``None``.
        bookkeeping (bool): add the four standard transforms. Defaults to ``True``.
        simulator_state (bool): each sub-env writes its MuJoCo state to ``"simulator_state"`` (float64,
            :class:`~torchrl_multicalf.envs.simulator_state.SimulatorState`, inside each sub-env so that
            parallel workers write it too), for
            :class:`~torchrl_multicalf.modules.simulator_critic.SimulatorCritic`; ``DoubleToFloat``
            then casts the other float64 entries only. Gymnasium MuJoCo envs only. Defaults to ``False``.

    Examples:
        >>> env = make_gym_env("Pendulum-v1", num_envs=2, max_episode_steps=5, seed=0)
        >>> env.batch_size
        torch.Size([2])
        >>> env.rollout(3)["next", "step_count"][0].flatten().tolist()
        [1, 2, 3]
        >>> lean = make_gym_env("Pendulum-v1", max_episode_steps=5, seed=0, bookkeeping=False)
        >>> rollout = lean.rollout(7, break_when_any_done=False)
        >>> rollout["next", "done"].flatten().tolist(), "step_count" in rollout["next"].keys()
        ([False, False, False, False, True, False, False], False)
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int; got {num_envs!r}.")
    if batch_mode not in ("serial", "parallel", "vector"):
        raise ValueError(f"batch_mode must be 'serial', 'parallel' or 'vector'; got {batch_mode!r}.")
    if not isinstance(bookkeeping, bool):
        raise TypeError(f"bookkeeping must be a bool; got {bookkeeping!r}.")
    if not isinstance(simulator_state, bool):
        raise TypeError(f"simulator_state must be a bool; got {simulator_state!r}.")
    gym_kwargs = dict(gym_kwargs or {})
    if batch_mode == "vector" and num_envs > 1 and (simulator_state or not bookkeeping):
        raise ValueError(
            "batch_mode='vector' runs with the standard transforms and without the simulator state; got "
            f"bookkeeping={bookkeeping}, simulator_state={simulator_state} (use batch_mode='serial')."
        )
    # an unbatched env gets SimulatorState as its first transform (a nested TransformedEnv would be unwrapped)
    per_sub_env = simulator_state and num_envs > 1
    if bookkeeping:
        make_one = functools.partial(_single_gym_env, env_name, device, gym_kwargs, per_sub_env)
    else:
        make_one = functools.partial(
            _lean_gym_env, env_name, device, _lean_time_limit(env_name, max_episode_steps, gym_kwargs), per_sub_env
        )
    base: EnvBase
    if num_envs == 1:
        base = make_one()
        if simulator_state:
            base = _with_simulator_state(base)
    elif batch_mode == "serial":
        base = SerialEnv(num_envs, make_one, device=device)
    elif batch_mode == "vector":
        base = GymBatchEnv(env_name, num_envs, gym_kwargs=gym_kwargs, device=device)
    else:
        # the workers leave Ctrl-C to the parent (see _in_worker)
        base = ParallelEnv(num_envs, functools.partial(_in_worker, make_one), device=device, mp_start_method="spawn")
    env: EnvBase = base
    if bookkeeping or extra_transforms:
        env = base if isinstance(base, TransformedEnv) else TransformedEnv(base)
        if bookkeeping:
            env.append_transform(_double_to_float(base, simulator_state))
            env.append_transform(StepCounter(max_steps=max_episode_steps))
            env.append_transform(InitTracker())
            env.append_transform(RewardSum())
        for transform in extra_transforms:
            env.append_transform(transform)
    if seed is not None:
        env.set_seed(seed)
    return env
