"""The one training loop of TD3 and PPO: collect, learn, log, evaluate, snapshot, checkpoint, stop on a signal.

The algorithms differ in what they do with a collected batch (a
:class:`~torchrl_multicalf.training.td3_learner.TD3Learner` fills its replay buffer and samples from it, a
:class:`~torchrl_multicalf.training.ppo_learner.PPOLearner` estimates advantages and runs its epochs) and in
what their checkpoints hold; everything around that is :class:`TrainingLoop`, and the checkpoint layout is assembled
in one place, :func:`~torchrl_multicalf.agents.checkpoint.checkpoint_payload`.

Why not :class:`torchrl.trainers.Trainer`: our checkpoints are a documented ``weights_only`` format that the
loaders, the ladder and the snapshots read (``Trainer`` writes its own state, through a legacy backend that TorchRL
0.14 deprecates or through ``torchrl.checkpoint``), so its saving would be switched off and redone in a hook; its
optimisation step sums a loss module's ``loss_*`` entries, where TD3's compiled critic and delayed actor steps and
PPO's per-epoch advantages are the learners' own; what remained would be the iteration over the collector, which is
the few lines below.
"""

from __future__ import annotations

import logging
import os
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import tqdm
from tensordict import TensorDictBase

from torchrl_multicalf.agents.checkpoint import (
    CheckpointError,
    checkpoint_payload,
    read_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
    write_snapshot,
)
from torchrl_multicalf.cli import ResumedConfig
from torchrl_multicalf.training.episode_tracker import EpisodeTracker
from torchrl_multicalf.training.helpers import (
    StopRequest,
    check_env_id,
    check_resumable,
    config_to_dict,
    eval_metrics,
    evaluate_episodes,
    evaluation_message,
    log_metrics,
    open_logger,
    plot_learning_curve,
    resolve_path,
    run_summary,
)
from torchrl_multicalf.training.schedule import TrainingSchedule

__all__ = ["Learner", "Resume", "TrainingLoop", "remaining_frames"]

log = logging.getLogger(__name__)


def remaining_frames(total_frames: int, frames: int) -> int:
    """The frames left to collect: ``collector.total_frames`` minus those a resumed checkpoint holds.

    Examples:
        >>> remaining_frames(1000, 400)
        600
        >>> remaining_frames(400, 400)
        Traceback (most recent call last):
        ...
        ValueError: checkpoint.resume already holds 400 frames >= collector.total_frames=400; raise \
collector.total_frames to train further.
    """
    if total_frames - frames <= 0:
        raise ValueError(
            f"checkpoint.resume already holds {frames} frames >= collector.total_frames={total_frames}; raise "
            "collector.total_frames to train further."
        )
    return total_frames - frames


class Learner(Protocol):
    """What :class:`TrainingLoop` needs of an algorithm."""

    algo: str  #: ``"td3"`` or ``"ppo"``: the checkpoint's ``algo``
    updates: int  #: gradient steps taken so far (kept in the checkpoint)

    def learn(self, batch: TensorDictBase, frames: int) -> dict[str, float]:
        """The gradient steps on a collected batch (``frames``: collected so far, this batch included); metrics."""

    def eval_policy(self) -> Any:
        """The policy to evaluate, reading raw observations."""

    def checkpoint_fields(self) -> dict[str, Any]:
        """``obs_dim``, ``action_spec``, ``network``, ``weights`` and ``obs_norm`` of the checkpoint."""

    def train_state(self, *, full: bool) -> dict[str, Any]:
        """What resuming needs (optimisers, the loss' target networks, normalisers); ``full=False``: a snapshot's
        payload is being built and large parts (the replay buffer) may be left out."""


@dataclass
class Resume:
    """A checkpoint to continue from: its payload, ``train_state`` and run folder, and the counters to go on with.

    Examples:
        >>> import os, tempfile
        >>> from torchrl_multicalf.agents.checkpoint import save_checkpoint
        >>> path = os.path.join(tempfile.mkdtemp(), "td3.pt")
        >>> _ = save_checkpoint(path, {"algo": "td3", "env_id": "Pendulum-v1", "frames": 400, "obs_dim": 3,
        ...     "action_low": 0.0, "action_high": 0.0, "network": {}, "weights": {},
        ...     "train_state": {"updates": 40, "eval_history": [[400, -1200.0, 30.0]]}})
        >>> r = Resume.read(path, algo="td3", env_id="Pendulum-v1")
        >>> r.frames, r.updates, r.eval_history, r.run_dir == Path(path).parent
        (400, 40, [[400, -1200.0, 30.0]], True)
        >>> Resume.read(path, algo="td3", env_id="Hopper-v5")
        Traceback (most recent call last):
        ...
        torchrl_multicalf.agents.checkpoint.CheckpointError: checkpoint '...td3.pt' was trained on 'Pendulum-v1'; ...
    """

    payload: dict[str, Any]
    train_state: dict[str, Any]
    run_dir: Path
    frames: int
    updates: int
    eval_history: list = field(default_factory=list)

    @classmethod
    def read(cls, path: str | os.PathLike, *, algo: str, env_id: str | None) -> Resume:
        """Reads a resumable checkpoint of ``algo`` trained on ``env_id`` (``None``: any env, e.g. before the run's
        own config names it); a clear error otherwise."""
        payload = read_checkpoint(path, algo=algo)
        if env_id is not None:
            check_env_id(payload, env_id, path)
        ts = dict(check_resumable(payload, path))
        if "buffer_dir" in ts:
            raise CheckpointError(
                f"checkpoint {str(path)!r} points at a replay-buffer folder ({ts['buffer_dir']!r}); this version does "
                "not load buffers from paths (TorchRL's ReplayBuffer.loads unpickles files there, so a tampered "
                "checkpoint could run code). Resume from a checkpoint written by this version (the buffer is stored "
                "inside it)."
            )
        return cls(
            payload=payload,
            train_state=ts,
            run_dir=Path(path).resolve().parent,
            frames=int(payload["frames"]),
            updates=int(ts["updates"]),
            eval_history=list(ts.get("eval_history", [])),
        )

    @classmethod
    def for_config(
        cls, cfg: Any, *, algo: str, overrides: Sequence[str], launch_dir: str | os.PathLike
    ) -> tuple[Resume | None, Any]:
        """The checkpoint a training config resumes from (``checkpoint.resume``, relative to ``launch_dir``) and the
        config to run with: the checkpoint's own settings with only ``overrides`` (the command line's) applied
        (:class:`~torchrl_multicalf.cli.ResumedConfig`, logged), its env checked against the result.
        ``(None, cfg)`` when the config does not resume."""
        if not cfg.checkpoint.resume:
            return None, cfg
        path = resolve_path(cfg.checkpoint.resume, launch_dir)
        resume = cls.read(path, algo=algo, env_id=None)
        resumed = ResumedConfig.build(cfg, resume.payload.get("config", {}), overrides)
        log.info("%s", resumed.describe(path))
        check_env_id(resume.payload, resumed.cfg.env.name, path)
        return resume, resumed.cfg

    def restore_rng(self) -> None:
        """Puts back the torch, NumPy and Python RNG states of the checkpoint: call it after everything is built,
        right before collecting, so the resumed run draws what the uninterrupted one would have."""
        set_rng_state(self.train_state["rng"])


class TrainingLoop:
    """Runs a collector and a learner to the frame budget, with the evaluations, snapshots and checkpoints due.

    After every batch: the learner learns from it; the episode and learner metrics, the evaluation's when one is due
    (deterministic actions on ``eval_env``), the frame rate and the time spent waiting for the batch and learning go
    to ``logger``; then a snapshot (weights only) and a checkpoint (everything resuming needs) when due. SIGINT and
    SIGTERM (a :class:`~torchrl_multicalf.training.helpers.StopRequest`) finish the current batch, write the
    checkpoint and leave. Checkpoints are written atomically.

    Args:
        collector (torchrl.collectors.BaseCollector): yields the batches (its ``total_frames``: what is left).
        learner (Learner): the algorithm.

    Keyword Args:
        env_id (str): the checkpoint's ``env_id``.
        config (dict): the run's config, stored in the checkpoint.
        schedule (TrainingSchedule): the evaluation, checkpoint and snapshot points.
        eval_env (EnvBase): the evaluation env (one episode per sub-env).
        max_steps (int): the evaluation episodes' length.
        checkpoint_path (path-like): the checkpoint file.
        snapshot_dir (path-like): where snapshots go.
        logger (torchrl.record.loggers.Logger, optional): where metrics go. Defaults to ``None``.
        frames (int): frames already trained (a resumed run). Defaults to ``0``.
        eval_history (list): ``[frames, mean, std]`` per earlier evaluation. Defaults to none.
        sync_weights (bool): call ``collector.update_policy_weights_()`` after each batch (collectors whose
            workers hold copies of the policy). Defaults to ``False``.
        progress_bar (bool): show a ``tqdm`` bar over the frame budget (with the frame rate and the last
            evaluation). Defaults to ``False``.
        run_dir (path-like, optional): the run folder :meth:`report` names. Defaults to the checkpoint's folder.
        scalars (path-like, optional): a CSV logger's ``scalars`` folder, from which :meth:`report` draws the
            learning curve. Defaults to ``None`` (no curve).

    Examples:
        A learner that only counts, on the mock env (:class:`~torchrl_multicalf.training.td3_learner.TD3Learner`
        and :class:`~torchrl_multicalf.training.ppo_learner.PPOLearner` are the real ones):

        >>> import os, tempfile
        >>> from torchrl.collectors import Collector
        >>> from torchrl_multicalf.testing import ConstantActor, MockEnv
        >>> class Counting:
        ...     algo, updates = "td3", 0
        ...     def learn(self, batch, frames):
        ...         self.updates += 1
        ...         return {"train/frames": float(frames)}
        ...     def eval_policy(self):
        ...         return ConstantActor([0.5])
        ...     def checkpoint_fields(self):
        ...         return {"obs_dim": 1, "action_low": 0.0, "action_high": 1.0, "network": {}, "weights": {}}
        ...     def train_state(self, *, full):
        ...         return {}
        >>> run = tempfile.mkdtemp()
        >>> loop = TrainingLoop(Collector(MockEnv([3]), ConstantActor([0.5]), frames_per_batch=4, total_frames=12,
        ...     auto_register_policy_transforms=False),
        ...     Counting(), env_id="mock", config={}, eval_env=MockEnv([2, 2]), max_steps=3,
        ...     checkpoint_path=os.path.join(run, "td3.pt"), snapshot_dir=os.path.join(run, "snapshots"),
        ...     schedule=TrainingSchedule(total_frames=12, eval_interval=8, checkpoint_interval=0))
        >>> loop.run(), loop.learner.updates, [h[0] for h in loop.eval_history], sorted(os.listdir(run))
        (12, 3, [8, 12], ['td3.pt'])
    """

    def __init__(
        self,
        collector,
        learner: Learner,
        *,
        env_id: str,
        config: Mapping[str, Any],
        schedule: TrainingSchedule,
        eval_env,
        max_steps: int,
        checkpoint_path: str | os.PathLike,
        snapshot_dir: str | os.PathLike,
        logger=None,
        frames: int = 0,
        eval_history: list | None = None,
        sync_weights: bool = False,
        progress_bar: bool = False,
        run_dir: str | os.PathLike | None = None,
        scalars: str | os.PathLike | None = None,
    ) -> None:
        self.collector, self.learner = collector, learner
        self.env_id, self.config = env_id, dict(config)
        self.schedule, self.eval_env, self.max_steps = schedule, eval_env, max_steps
        self.checkpoint_path, self.snapshot_dir = Path(checkpoint_path), Path(snapshot_dir)
        self.logger, self.frames = logger, frames
        self.eval_history = list(eval_history or [])
        self.sync_weights, self.progress_bar = sync_weights, progress_bar
        self.run_dir = Path(run_dir) if run_dir is not None else self.checkpoint_path.parent
        self.scalars = Path(scalars) if scalars is not None else None

    @classmethod
    def from_config(
        cls,
        cfg,
        collector,
        learner: Learner,
        *,
        eval_env,
        run_dir: str | os.PathLike,
        resume: Resume | None = None,
        sync_weights: bool = False,
    ) -> TrainingLoop:
        """The loop of a training config (``conf/td3.yaml``, ``conf/ppo.yaml``): its logger (continuing a resumed
        run's), schedule, checkpoint and snapshot paths (relative ones inside ``run_dir``) and progress bar."""
        run_dir = Path(run_dir)
        logger = open_logger(
            cfg.logger.backend,
            cfg.logger.exp_name,
            run_dir,
            state=resume.train_state.get("logger") if resume is not None else None,
            wandb_kwargs=cfg.logger.get("wandb_kwargs"),
        )
        frames = resume.frames if resume is not None else 0
        csv_logger = logger is not None and cfg.logger.backend == "csv"
        return cls(
            collector,
            learner,
            env_id=cfg.env.name,
            config=config_to_dict(cfg),
            schedule=TrainingSchedule.from_config(cfg, frames=frames),
            eval_env=eval_env,
            max_steps=cfg.env.max_episode_steps,
            checkpoint_path=resolve_path(cfg.checkpoint.path, run_dir),
            snapshot_dir=resolve_path(cfg.checkpoint.snapshot_dir, run_dir),
            logger=logger,
            frames=frames,
            eval_history=resume.eval_history if resume is not None else None,
            sync_weights=sync_weights,
            progress_bar=cfg.logger.progress_bar,
            run_dir=run_dir,
            scalars=run_dir / cfg.logger.exp_name / "scalars" if csv_logger else None,
        )

    def payload(self, *, full: bool = True) -> dict[str, Any]:
        """The checkpoint of the run as it stands (``full=False``: for a snapshot, which keeps no ``train_state``)."""
        train_state: dict[str, Any] = {}
        if full:
            train_state = {
                **self.learner.train_state(full=True),
                "updates": int(self.learner.updates),
                "rng": rng_state(),
                "eval_history": self.eval_history,
                "logger": self.logger.state_dict() if self.logger is not None else None,
            }
        return checkpoint_payload(
            algo=self.learner.algo,
            env_id=self.env_id,
            frames=self.frames,
            config=self.config,
            train_state=train_state,
            **self.learner.checkpoint_fields(),
        )

    def evaluate(self) -> dict[str, float]:
        """Deterministic episodes of the learner's evaluation policy on ``eval_env``; appends to ``eval_history``."""
        metrics = eval_metrics(*evaluate_episodes(self.eval_env, self.learner.eval_policy(), max_steps=self.max_steps))
        log.info(evaluation_message(self.frames, metrics, self.eval_env.batch_size.numel()))
        self.eval_history.append([self.frames, metrics["eval/reward"], metrics["eval/reward_std"]])
        return metrics

    def run(self) -> int:
        """Trains to the frame budget (or a stop request) and shuts the collector down; returns the frames."""
        episodes = EpisodeTracker()  # train/reward and train/episode_length, from the batches
        pbar = tqdm.tqdm(total=self.schedule.total_frames, initial=self.frames, disable=not self.progress_bar)
        t0, start_frames, last_eval = time.perf_counter(), self.frames, float("nan")
        with StopRequest() as stop:
            t_wait = time.perf_counter()
            for batch in self.collector:
                t_collected = time.perf_counter()
                batch_frames = batch.numel()
                self.frames += batch_frames
                metrics = episodes.metrics(batch)
                t_train = time.perf_counter()
                metrics.update(self.learner.learn(batch, self.frames))
                t_learned = time.perf_counter()
                if self.sync_weights:
                    self.collector.update_policy_weights_()
                due = self.schedule.advance(self.frames, stop)
                if due.evaluate:
                    metrics.update(self.evaluate())
                    last_eval = metrics["eval/reward"]
                metrics["time/fps"] = (self.frames - start_frames) / (time.perf_counter() - t0)
                metrics["time/collect"] = t_collected - t_wait  # waiting for the collector's batch
                metrics["time/train"] = t_learned - t_train  # the learner's work on the batch
                log_metrics(self.logger, metrics, self.frames)
                pbar.update(batch_frames)
                pbar.set_postfix(fps=f"{metrics['time/fps']:.0f}", eval=f"{last_eval:.0f}")
                if due.snapshot:
                    write_snapshot(self.snapshot_dir, self.payload(full=False))
                if due.checkpoint:
                    save_checkpoint(self.checkpoint_path, self.payload())
                if due.stop:
                    log.info(stop.message(self.frames, self.checkpoint_path))
                    break
                t_wait = time.perf_counter()
        self.collector.shutdown()
        pbar.close()
        return self.frames

    def report(self, *, title: str) -> str:
        """What a training script prints when it ends (:func:`~torchrl_multicalf.training.helpers.run_summary`),
        after drawing the learning curve into ``run_dir/learning_curve.png`` when there are ``scalars``."""
        curve = None
        if self.scalars is not None:
            curve = plot_learning_curve(self.scalars, self.run_dir / "learning_curve.png", title=title)
        return run_summary(self.run_dir, self.checkpoint_path, self.frames, self.eval_history, learning_curve=curve)
