"""The published accounting, for the envs' and fallbacks' exactness tests (the package's runner, with the test data)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
import torch

from torchrl_multicalf.evaluation import run_trials

DATA = Path(__file__).resolve().parents[1] / "data"


def published_rows(name: str) -> list[list[str]]:
    """The rows of ``tests/data/<name>``, split on whitespace."""
    return [line.split() for line in (DATA / name).read_text().splitlines()]


def run_published(
    env_id: str, controller: torch.nn.Module, seeds: Sequence[int], in_goal: Callable[[np.ndarray], np.ndarray]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(returns, lengths, goal)`` of :func:`~torchrl_multicalf.evaluation.run_trials`."""
    out = run_trials(env_id, controller, seeds, in_goal=in_goal)
    return out.returns, out.lengths, out.goal
