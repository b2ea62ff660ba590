"""Pieces shared by the training scripts: logging, evaluation, learning curves, config I/O."""

from __future__ import annotations

import csv
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type
from torchrl.record.loggers import Logger, get_logger

from torchrl_multicalf.evaluation import first_episode_stats

__all__ = [
    "config_to_dict",
    "evaluate_episodes",
    "log_metrics",
    "make_logger",
    "plot_learning_curve",
    "resolve_path",
]


def config_to_dict(cfg: DictConfig) -> dict[str, Any]:
    """A resolved, plain-Python copy of a Hydra config (safe for ``weights_only`` checkpoints).

    Examples:
        >>> config_to_dict(OmegaConf.create({"a": {"b": [1, 2]}, "c": "${a.b}"}))
        {'a': {'b': [1, 2]}, 'c': [1, 2]}
    """
    out = OmegaConf.to_container(cfg, resolve=True)
    assert isinstance(out, dict)
    return out  # type: ignore[return-value]


def resolve_path(path: str | os.PathLike, root: str | os.PathLike) -> Path:
    """``path`` itself when absolute, else relative to ``root`` (the Hydra run folder).

    Examples:
        >>> str(resolve_path("a.pt", "/tmp/run")), str(resolve_path("/x/a.pt", "/tmp/run"))
        ('/tmp/run/a.pt', '/x/a.pt')
    """
    p = Path(path)
    return p if p.is_absolute() else Path(root) / p


def make_logger(backend: str | None, exp_name: str, log_dir: str | os.PathLike) -> Logger | None:
    """TorchRL logger (``"csv"``, ``"tensorboard"``, ``"wandb"``...) writing under ``log_dir``.

    An empty backend disables logging.

    Examples:
        >>> make_logger("", "x", "/tmp") is None
        True
    """
    if not backend:
        return None
    if backend == "csv":
        return get_logger("csv", logger_name=str(log_dir), experiment_name=exp_name)
    if backend == "tensorboard":
        return get_logger("tensorboard", logger_name=str(log_dir), experiment_name=exp_name)
    if backend == "wandb":
        return get_logger("wandb", logger_name=str(log_dir), experiment_name=exp_name, project=exp_name)
    raise ValueError(f"logger.backend must be '', 'csv', 'tensorboard' or 'wandb'; got {backend!r}.")


def log_metrics(logger: Logger | None, metrics: Mapping[str, float], step: int) -> None:
    """Logs every scalar in ``metrics`` at ``step`` (no-op without a logger)."""
    if logger is None:
        return
    for name, value in metrics.items():
        logger.log_scalar(name, float(value), step=step)


@torch.no_grad()
def evaluate_episodes(env: EnvBase, policy, *, max_steps: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Deterministic returns and lengths of one episode per sub-env of ``env``.

    Args:
        env (EnvBase): a (batched) env whose episodes end within ``max_steps``.
        policy: the actor.

    Keyword Args:
        max_steps (int): rollout length; every sub-env's first episode must end by then.

    Returns:
        ``(returns, lengths)``, one entry per sub-env.
    """
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(max_steps, policy, break_when_any_done=False)
    returns, lengths, _ = first_episode_stats(rollout)
    return returns.reshape(-1), lengths.reshape(-1)


def _read_scalar_csv(path: Path) -> tuple[list[float], list[float]]:
    xs, ys = [], []
    if path.is_file():
        with open(path) as f:
            for row in csv.reader(f):
                if len(row) == 2:
                    xs.append(float(row[0]))
                    ys.append(float(row[1]))
    return xs, ys


def plot_learning_curve(scalars_dir: str | os.PathLike, out_png: str | os.PathLike, *, title: str) -> Path:
    """Plots ``train/reward`` and ``eval/reward`` from a TorchRL CSV logger folder to a PNG.

    Args:
        scalars_dir (path-like): the CSV logger's ``scalars`` folder.
        out_png (path-like): output image.

    Keyword Args:
        title (str): figure title.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scalars_dir = Path(scalars_dir)
    fig, ax = plt.subplots(figsize=(6, 4))
    for name, style in (("train/reward", "-"), ("eval/reward", "o-")):
        xs, ys = _read_scalar_csv(scalars_dir / f"{name}.csv")
        if xs:
            ax.plot(xs, ys, style, label=name, markersize=3, linewidth=1)
    ax.set_xlabel("frames")
    ax.set_ylabel("episode return")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    out_png = Path(out_png)
    out_png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out_png, dpi=120)
    plt.close(fig)
    return out_png
