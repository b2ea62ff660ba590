"""Environment factories shared by training, evaluation and the Multi-CALF examples."""

from __future__ import annotations

import functools
from collections.abc import Sequence
from typing import Literal

import torch
from torchrl.envs import (
    DoubleToFloat,
    EnvBase,
    GymEnv,
    InitTracker,
    ParallelEnv,
    RewardSum,
    SerialEnv,
    StepCounter,
    Transform,
    TransformedEnv,
)

__all__ = ["make_gym_env"]

BatchMode = Literal["serial", "parallel"]


def _single_gym_env(env_name: str, device: torch.device | str | None, gym_kwargs: dict) -> EnvBase:
    return GymEnv(env_name, device=device, **gym_kwargs)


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
) -> TransformedEnv:
    """Builds a (batched) Gymnasium env with the project's standard transforms.

    The transforms are, in order: ``DoubleToFloat`` (MuJoCo observations are float64),
    ``StepCounter(max_steps=max_episode_steps)``, ``InitTracker`` (Multi-CALF and the
    primers need ``is_init``), ``RewardSum`` (``episode_reward``), then ``extra_transforms``.

    Args:
        env_name (str): a Gymnasium id, e.g. ``"Hopper-v5"``.

    Keyword Args:
        num_envs (int): number of sub-envs. ``1`` gives an unbatched env. Defaults to ``1``.
        batch_mode (str): ``"serial"`` (:class:`~torchrl.envs.SerialEnv`, best on few cores) or
            ``"parallel"`` (:class:`~torchrl.envs.ParallelEnv`). Defaults to ``"serial"``.
        max_episode_steps (int or None): truncation horizon enforced by ``StepCounter``.
            Defaults to ``1000``.
        seed (int or None): seed passed to ``env.set_seed``. Defaults to ``None`` (unseeded).
        extra_transforms (sequence of Transform): appended after the standard ones.
            Defaults to ``()``.
        gym_kwargs (dict, optional): passed to ``gymnasium.make`` (e.g. ``{"max_episode_steps": 400}``
            to lift Gymnasium's own time limit). Defaults to ``None``.
        device (torch.device, optional): env device. Defaults to ``None``.

    Examples:
        >>> env = make_gym_env("Pendulum-v1", num_envs=2, max_episode_steps=5, seed=0)
        >>> env.batch_size
        torch.Size([2])
        >>> env.rollout(3)["next", "step_count"][0].flatten().tolist()
        [1, 2, 3]
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int; got {num_envs!r}.")
    if batch_mode not in ("serial", "parallel"):
        raise ValueError(f"batch_mode must be 'serial' or 'parallel'; got {batch_mode!r}.")
    make_one = functools.partial(_single_gym_env, env_name, device, dict(gym_kwargs or {}))
    base: EnvBase
    if num_envs == 1:
        base = make_one()
    elif batch_mode == "serial":
        base = SerialEnv(num_envs, make_one, device=device)
    else:
        base = ParallelEnv(num_envs, make_one, device=device, mp_start_method="spawn")
    env = TransformedEnv(base)
    env.append_transform(DoubleToFloat())
    env.append_transform(StepCounter(max_steps=max_episode_steps))
    env.append_transform(InitTracker())
    env.append_transform(RewardSum())
    for transform in extra_transforms:
        env.append_transform(transform)
    if seed is not None:
        env.set_seed(seed)
    return env
