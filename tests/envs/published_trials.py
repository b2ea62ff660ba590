"""The published accounting of the CALF line's trials, written out for the envs' and fallbacks' exactness tests."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import gymnasium as gym
import numpy as np
import torch
from tensordict import TensorDict

import torchrl_multicalf.envs  # noqa: F401  (registers the ids)

DATA = Path(__file__).resolve().parents[1] / "experiments" / "data"


def published_rows(name: str) -> list[list[str]]:
    """The rows of ``tests/experiments/data/<name>``, split on whitespace."""
    return [line.split() for line in (DATA / name).read_text().splitlines()]


def run_published(
    env_id: str,
    controller: torch.nn.Module,
    seeds: Sequence[int],
    in_goal: Callable[[np.ndarray], np.ndarray],
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Trial ``i`` from ``reset(seed=seeds[i])``, one env each, stepped together until every episode is done.

    The published accounting: float32 rewards masked after the first ``terminated or truncated``, summed step
    after step in float32; the goal is reached when an active step terminates in it or the final observation
    lies in it. Returns ``(returns, lengths, goal)``.
    """
    envs = [gym.make(env_id) for _ in seeds]
    observation = np.stack([env.reset(seed=int(seed))[0] for env, seed in zip(envs, seeds, strict=True)])
    returns = np.zeros(len(seeds), dtype=np.float32)
    lengths = np.zeros(len(seeds), dtype=np.int64)
    goal = np.zeros(len(seeds), dtype=bool)
    active = np.ones(len(seeds), dtype=bool)
    while active.any():
        td = TensorDict(observation=torch.from_numpy(observation), batch_size=[len(seeds)])
        action = controller(td)["action"].numpy()
        for i in np.flatnonzero(active):
            obs, reward, terminated, truncated, _ = envs[i].step(action[i])
            returns[i] = np.float32(returns[i] + np.float32(reward))
            lengths[i] += 1
            observation[i] = obs
            if terminated or truncated:
                active[i] = False
                goal[i] = bool(in_goal(obs))
    for env in envs:
        env.close()
    return returns, lengths, goal
