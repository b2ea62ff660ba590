"""Pieces shared by the training scripts: logging, evaluation, learning curves, config I/O."""

from __future__ import annotations

import csv
import logging
import os
import signal
import warnings
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf
from torchrl.envs import EnvBase, ExplorationType, set_exploration_type
from torchrl.record.loggers import Logger, get_logger

from torchrl_multicalf.evaluation.episodes import first_episode_stats

__all__ = [
    "StopRequest",
    "check_env_id",
    "check_resumable",
    "config_to_dict",
    "episode_std",
    "eval_metrics",
    "evaluate_episodes",
    "evaluation_message",
    "ignore_interrupts",
    "log_metrics",
    "make_adam",
    "open_logger",
    "plot_learning_curve",
    "quiet_third_party_warnings",
    "repo_relative",
    "resolve_path",
    "run_summary",
    "worker_init",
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


def repo_relative(path: str | os.PathLike, root: str | os.PathLike) -> str:
    """``path`` relative to ``root`` (the repository) when inside it, else as given: results files must not hold
    this machine's paths.

    Examples:
        >>> repo_relative("/repo/checkpoints/a.pt", "/repo"), repo_relative("/elsewhere/a.pt", "/repo")
        ('checkpoints/a.pt', '/elsewhere/a.pt')
    """
    resolved, root = Path(path).resolve(), Path(root).resolve()
    return resolved.relative_to(root).as_posix() if resolved.is_relative_to(root) else str(path)


def open_logger(
    backend: str | None,
    exp_name: str,
    run_dir: str | os.PathLike,
    *,
    state: Mapping[str, Any] | None = None,
    wandb_kwargs: Mapping[str, Any] | None = None,
) -> Logger | None:
    """TorchRL's :func:`~torchrl.record.loggers.get_logger` writing under ``run_dir``, resumed in place.

    ``state`` is a saved ``Logger.state_dict()`` (from a checkpoint): the CSV/TensorBoard logs
    continue in ``run_dir`` with their counters. The saved ``log_dir`` is never used, so a
    checkpoint cannot point the logger at another folder. An empty backend disables logging.

    Examples:
        >>> open_logger("", "x", "/tmp") is None
        True
    """
    if not backend:
        return None
    kwargs: dict[str, Any] = {}
    if backend == "wandb":
        kwargs["wandb_kwargs"] = dict(wandb_kwargs or {})
    if state is not None:
        state = {**state, "log_dir": os.path.abspath(run_dir), "exp_name": exp_name}
    return get_logger(backend, logger_name=str(run_dir), experiment_name=exp_name, state_dict=state, **kwargs)


class StopRequest:
    """Turns SIGINT and SIGTERM into a flag that a training loop checks between batches.

    Inside the ``with`` block the first signal sets ``signal_name`` (the loop then writes a
    final checkpoint and returns); a second SIGINT interrupts at once. The previous handlers are
    restored on exit.

    Examples:
        >>> import os, signal
        >>> with StopRequest() as stop:
        ...     os.kill(os.getpid(), signal.SIGTERM)
        ...     stop.signal_name
        'SIGTERM'
    """

    def __init__(self) -> None:
        self.signal_name: str | None = None
        self._previous: dict[int, Any] = {}

    def _handle(self, signum, frame) -> None:
        if self.signal_name is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.signal_name = signal.Signals(signum).name

    def __enter__(self) -> StopRequest:
        for sig in (signal.SIGINT, signal.SIGTERM):
            self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)

    def __bool__(self) -> bool:
        return self.signal_name is not None

    def message(self, frames: int, checkpoint: str | os.PathLike) -> str:
        """The line a training script prints when it stops on the signal.

        Examples:
            >>> stop = StopRequest()
            >>> stop.signal_name = "SIGTERM"
            >>> print(stop.message(4000, "td3.pt"))
            SIGTERM: stopped at 4000 frames; checkpoint written to td3.pt. Resume with checkpoint.resume=td3.pt
        """
        return (
            f"{self.signal_name}: stopped at {frames} frames; checkpoint written to {checkpoint}. "
            f"Resume with checkpoint.resume={checkpoint}"
        )


def ignore_interrupts() -> None:
    """A collector worker's ``init_fn``: ignore SIGINT, so that a terminal's Ctrl-C stops only the trainer.

    A terminal sends Ctrl-C to the whole process group. Without this, each worker process ends on its
    ``KeyboardInterrupt`` before the trainer has written its final checkpoint, and the trainer's next
    batch fails (``At least one process failed: worker 0 (exit code 0)``). With it, the trainer's
    :class:`StopRequest` finishes the batch, writes the checkpoint and shuts the workers down itself.
    SIGTERM is left as it is: it is sent to one process, and the trainer's shutdown stops the workers.

    Examples:
        >>> import signal
        >>> previous = signal.getsignal(signal.SIGINT)
        >>> ignore_interrupts()
        >>> signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        True
        >>> _ = signal.signal(signal.SIGINT, previous)
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def run_summary(
    run_dir: str | os.PathLike,
    checkpoint: str | os.PathLike,
    frames: int,
    eval_history: list,
    *,
    learning_curve: str | os.PathLike | None = None,
) -> str:
    """What a training script prints when it ends: where its results are and its last evaluation.

    Args:
        run_dir (path-like): the run folder.
        checkpoint (path-like): the final checkpoint.
        frames (int): the frames trained.
        eval_history (list): ``[frames, mean return, std]`` per evaluation, as the checkpoints store it.

    Keyword Args:
        learning_curve (path-like, optional): the learning-curve image, when one was written. Defaults to ``None``.

    Examples:
        >>> print(run_summary("outputs/td3/x", "outputs/td3/x/td3.pt", 4000, [[2000, 10.0, 1.0], [4000, 12.5, 0.5]]))
        run folder: outputs/td3/x
        final checkpoint: outputs/td3/x/td3.pt (4000 frames)
        last evaluation: return 12.5 +/- 0.5 at 4000 frames
        >>> print(run_summary("r", "r/ppo.pt", 128, [], learning_curve="r/learning_curve.png"))
        run folder: r
        final checkpoint: r/ppo.pt (128 frames)
        last evaluation: none yet (logger.eval_interval)
        learning curve: r/learning_curve.png
    """
    lines = [f"run folder: {run_dir}", f"final checkpoint: {checkpoint} ({frames} frames)"]
    if eval_history:
        at, mean, std = eval_history[-1][:3]
        lines.append(f"last evaluation: return {mean:.1f} +/- {std:.1f} at {int(at)} frames")
    else:
        lines.append("last evaluation: none yet (logger.eval_interval)")
    if learning_curve is not None:
        lines.append(f"learning curve: {learning_curve}")
    return "\n".join(lines)


#: Messages of other libraries that a training run triggers on every run and that say nothing about it. Each is
#: matched exactly (message, category or logger, and the library that issues it), so that a new warning still shows.
_THIRD_PARTY_WARNINGS = (
    # tensordict's to_module reads a torch config that torch 2.13 deprecated (tensordict 0.14.3, tensordict/utils.py)
    (r"torch\._dynamo\.config\.inline_inbuilt_nn_modules is deprecated", FutureWarning, r"tensordict\."),
    # tensordict locks TorchRL's loss parameters inside our compiled update steps; the check it skips is eager-only
    (r"Using lock_\(\) inside a compiled graph", UserWarning, r"tensordict\."),
)
_THIRD_PARTY_LOGS = {
    # torch.optim wraps Optimizer.step in record_function; Dynamo drops the profiler range inside a compiled step
    "torch._dynamo.variables.ctx_manager": "Profiler record function %s will be ignored",
    # the compiled PPO step's gradient clipping (_foreach_norm) has no C shim for inductor's C++ wrapper yet
    "torch._inductor.ir": "%s is missing a c-shim implementation, using proxy executor as fallback",
}


class _DropMessage(logging.Filter):
    def __init__(self, template: str) -> None:
        super().__init__()
        self.template = template

    def filter(self, record: logging.LogRecord) -> bool:
        return record.msg != self.template


def quiet_third_party_warnings() -> None:
    """Silences, one by one, the other libraries' warnings that every training run printed (and nothing else).

    The training scripts call it first, and their collector workers through :func:`worker_init`. Each filter
    names the message, the category (or the logger) and the library, so that any other warning still shows.
    Calling it twice adds nothing.

    Examples:
        >>> import warnings
        >>> quiet_third_party_warnings()
        >>> with warnings.catch_warnings(record=True) as caught:
        ...     warnings.simplefilter("always")
        ...     quiet_third_party_warnings()  # catch_warnings restored the filters; install them in the block
        ...     warnings.warn_explicit("Using lock_() inside a compiled graph: ...", UserWarning, "u.py", 1,
        ...                            module="tensordict.utils")
        ...     warnings.warn_explicit("Using lock_() inside a compiled graph: ...", UserWarning, "m.py", 1,
        ...                            module="mine")
        >>> [w.filename for w in caught]  # the same message from another module still shows
        ['m.py']
    """
    for message, category, module in _THIRD_PARTY_WARNINGS:
        warnings.filterwarnings("ignore", message=message, category=category, module=module)
    for name, template in _THIRD_PARTY_LOGS.items():
        logger = logging.getLogger(name)
        if not any(isinstance(f, _DropMessage) and f.template == template for f in logger.filters):
            logger.addFilter(_DropMessage(template))


def worker_init() -> None:
    """A collector worker's ``init_fn``: :func:`ignore_interrupts` and :func:`quiet_third_party_warnings`.

    Examples:
        >>> import signal
        >>> previous = signal.getsignal(signal.SIGINT)
        >>> worker_init()
        >>> signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        True
        >>> _ = signal.signal(signal.SIGINT, previous)
    """
    ignore_interrupts()
    quiet_third_party_warnings()


def check_env_id(payload: Mapping[str, Any], env_id: str, path: str | os.PathLike) -> None:
    """``CheckpointError`` unless the checkpoint was trained on ``env_id``.

    Examples:
        >>> check_env_id({"env_id": "Hopper-v5"}, "Walker2d-v5", "td3.pt")
        Traceback (most recent call last):
        ...
        torchrl_multicalf.agents.checkpoint.CheckpointError: ... trained on 'Hopper-v5'; this run is on 'Walker2d-v5'...
    """
    from torchrl_multicalf.agents.checkpoint import CheckpointError

    if payload.get("env_id") != env_id:
        raise CheckpointError(
            f"checkpoint {str(path)!r} was trained on {payload.get('env_id')!r}; this run is on {env_id!r}. "
            "Resume it with env.name set to its env, or start a new run."
        )


def check_resumable(payload: Mapping[str, Any], path: str | os.PathLike) -> Mapping[str, Any]:
    """The checkpoint's ``train_state``; ``CheckpointError`` naming the file when it has none (weights only).

    The shipped release checkpoints under ``checkpoints/`` (except ``checkpoints/hopper-v5/ppo.pt`` and
    ``checkpoints/pendulum-v1/td3.pt``), the checkpoint ladder and the snapshots hold weights only: they
    load for evaluation but cannot continue training.

    Examples:
        >>> check_resumable({"train_state": {"updates": 3}}, "td3.pt")
        {'updates': 3}
        >>> check_resumable({"algo": "td3"}, "checkpoints/hopper-v5/td3.pt")
        Traceback (most recent call last):
        ...
        torchrl_multicalf.agents.checkpoint.CheckpointError: checkpoint '...td3.pt' is a weights-only checkpoint ...
    """
    from torchrl_multicalf.agents.checkpoint import CheckpointError

    ts = payload.get("train_state")
    if not ts:
        raise CheckpointError(
            f"checkpoint {str(path)!r} is a weights-only checkpoint (a release checkpoint from checkpoints/, a "
            "ladder rung or a snapshot): it holds the networks but no train_state (optimisers, RNG, replay buffer), "
            "so training cannot continue from it. Load it for evaluation (load_td3/load_ppo, scripts/evaluate.py), "
            "or resume from the checkpoint a run of your own wrote in its run folder (e.g. outputs/td3/<date>/td3.pt)."
        )
    return ts


def episode_std(returns: torch.Tensor) -> float:
    """The standard deviation of evaluation returns; ``0.0`` for a single episode (not NaN).

    Examples:
        >>> episode_std(torch.tensor([3.0])), episode_std(torch.tensor([1.0, 3.0]))
        (0.0, 1.4142135381698608)
    """
    return returns.std().item() if returns.numel() > 1 else 0.0


def eval_metrics(
    returns: torch.Tensor, lengths: torch.Tensor, finished: torch.Tensor | None = None
) -> dict[str, float]:
    """The ``eval/*`` scalars of one evaluation, over the episodes that ended within the rollout.

    An episode that had not ended when the rollout stopped has a partial return: it is left out of
    the means and counted in ``eval/unfinished`` (NaN means when no episode ended).

    Args:
        returns (torch.Tensor): one return per episode.
        lengths (torch.Tensor): one length per episode.
        finished (torch.Tensor, optional): which episodes ended. Defaults to ``None`` (all).

    Examples:
        >>> eval_metrics(torch.tensor([2.0]), torch.tensor([5]))
        {'eval/reward': 2.0, 'eval/reward_std': 0.0, 'eval/episode_length': 5.0, 'eval/unfinished': 0.0}
        >>> eval_metrics(torch.tensor([2.0, 4.0, 9.0]), torch.tensor([5, 7, 9]), torch.tensor([True, True, False]))
        {'eval/reward': 3.0, 'eval/reward_std': 1.4142135381698608, 'eval/episode_length': 6.0, 'eval/unfinished': 1.0}
    """
    if finished is None:
        finished = torch.ones(returns.shape, dtype=torch.bool)
    returns, lengths = returns[finished], lengths[finished]
    return {
        "eval/reward": returns.mean().item(),
        "eval/reward_std": episode_std(returns),
        "eval/episode_length": lengths.float().mean().item(),
        "eval/unfinished": float((~finished).sum()),
    }


def evaluation_message(frames: int, metrics: Mapping[str, float], episodes: int) -> str:
    """The line a training script logs after an evaluation (from :func:`eval_metrics`' scalars).

    Examples:
        >>> evaluation_message(4000, eval_metrics(torch.tensor([2.0, 4.0]), torch.tensor([5, 7])), 2)
        'evaluation at 4000 frames: return 3.0 +/- 1.4 (2 episodes)'
        >>> evaluation_message(10, {"eval/reward": 1.0, "eval/reward_std": 0.0, "eval/unfinished": 1.0}, 2)
        'evaluation at 10 frames: return 1.0 +/- 0.0 (2 episodes, 1 unfinished and left out)'
    """
    unfinished = int(metrics.get("eval/unfinished", 0))
    note = f", {unfinished} unfinished and left out" if unfinished else ""
    return (
        f"evaluation at {frames} frames: return {metrics['eval/reward']:.1f} +/- {metrics['eval/reward_std']:.1f} "
        f"({episodes} episodes{note})"
    )


def log_metrics(logger: Logger | None, metrics: Mapping[str, float], step: int) -> None:
    """Logs every scalar in ``metrics`` at ``step`` (no-op without a logger)."""
    if logger is None:
        return
    for name, value in metrics.items():
        logger.log_scalar(name, float(value), step=step)


def make_adam(
    params,
    *,
    lr: float,
    eps: float,
    fused: bool = False,
    state: Mapping[str, Any] | None = None,
) -> torch.optim.Adam:
    """``torch.optim.Adam`` as the training configs ask for it, optionally restored from ``state``.

    ``fused=True`` uses torch's fused Adam kernel (one kernel per step instead of a dozen per
    parameter tensor): the same update up to float rounding, and on this project's CPU 6-16%
    off a TD3 update cycle (``docs/benchmarks.md``). A restored ``state`` keeps its moments and step
    counts but runs with the ``fused`` asked for now (``load_state_dict`` would otherwise bring back
    the setting it was saved with).

    Examples:
        >>> w = torch.nn.Parameter(torch.ones(3))
        >>> opt = make_adam([w], lr=0.1, eps=1e-8, fused=True)
        >>> w.sum().backward(); opt.step()
        >>> w.detach().tolist(), opt.param_groups[0]["fused"]
        ([0.9000000357627869, 0.9000000357627869, 0.9000000357627869], True)
        >>> again = make_adam([w], lr=0.1, eps=1e-8, fused=False, state=opt.state_dict())
        >>> again.param_groups[0]["fused"], int(again.state[w]["step"])
        (False, 1)
    """
    if not isinstance(fused, bool):
        raise TypeError(f"optim.fused must be true or false; got {fused!r}.")
    optimizer = torch.optim.Adam(params, lr=lr, eps=eps, fused=fused)
    if state is not None:
        optimizer.load_state_dict(dict(state))
        for group in optimizer.param_groups:
            group["fused"] = fused
            group["foreach"] = None
    return optimizer


@torch.no_grad()
def evaluate_episodes(env: EnvBase, policy, *, max_steps: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Deterministic returns, lengths and completion flags of one episode per sub-env of ``env``.

    Args:
        env (EnvBase): a (batched) env whose episodes should end within ``max_steps``.
        policy: the actor.

    Keyword Args:
        max_steps (int): rollout length.

    Returns:
        ``(returns, lengths, finished)``, one entry per sub-env: ``finished`` is False where the
        episode had not ended after ``max_steps`` steps (its return is a partial sum; :func:`eval_metrics`
        leaves it out and counts it).

    Examples:
        >>> from torchrl_multicalf.testing import ConstantActor, MockEnv
        >>> env = MockEnv([2, 5])
        >>> returns, lengths, finished = evaluate_episodes(env, ConstantActor([0.5]), max_steps=3)
        >>> lengths.tolist(), finished.tolist()
        ([2, 3], [True, False])
    """
    with set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(max_steps, policy, break_when_any_done=False)
    returns, lengths, finished = first_episode_stats(rollout)
    return returns.reshape(-1), lengths.reshape(-1), finished.reshape(-1)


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
    from matplotlib.figure import Figure  # the object API: no backend is chosen for the caller (a notebook keeps its)

    scalars_dir = Path(scalars_dir)
    fig = Figure(figsize=(6, 4))
    ax = fig.subplots()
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
    return out_png
