"""When a training loop evaluates, writes snapshots and checkpoints, and stops: one schedule both trainers own."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from torchrl_multicalf.agents.checkpoint import snapshot_due

__all__ = ["Due", "TrainingSchedule"]


@dataclass(frozen=True)
class Due:
    """What is due after one collector batch (:meth:`TrainingSchedule.advance`)."""

    evaluate: bool  #: an evaluation point was reached, or training finished
    snapshot: bool  #: a weights-only snapshot point was crossed
    checkpoint: bool  #: a checkpoint point was reached, training finished, or a stop was requested
    finished: bool  #: the frame budget is spent
    stop: bool  #: a stop was requested (SIGINT or SIGTERM); write the checkpoint, then leave the loop


class TrainingSchedule:
    """The frame points of a training run: evaluations, checkpoints, snapshots and the end.

    Both training scripts own one, built from their config (:meth:`from_config`), and ask it after every
    collector batch what is due. A resumed run starts it at its checkpoint's frame count, so the points
    continue where they were: the next evaluation and checkpoint are the first multiples of their intervals
    after ``frames``.

    Keyword Args:
        total_frames (int): the frame budget.
        eval_interval (int): evaluate every N frames (and at the end).
        checkpoint_interval (int): checkpoint every N frames (and at the end); ``0``: only at the end.
        snapshot_interval (int): weights-only snapshot every N frames from ``snapshot_start``; ``0``: none.
            Defaults to ``0``.
        snapshot_start (int): the first snapshot point. Defaults to ``0``.
        frames (int): frames already collected (a resumed run). Defaults to ``0``.

    Examples:
        >>> s = TrainingSchedule(total_frames=1000, eval_interval=400, checkpoint_interval=0, snapshot_interval=300)
        >>> [(f, due.evaluate, due.snapshot) for f in (200, 400, 600) for due in [s.advance(f)]]
        [(200, False, False), (400, True, True), (600, False, True)]
        >>> due = s.advance(1000)
        >>> due.evaluate, due.checkpoint, due.finished
        (True, True, True)
    """

    def __init__(
        self,
        *,
        total_frames: int,
        eval_interval: int,
        checkpoint_interval: int,
        snapshot_interval: int = 0,
        snapshot_start: int = 0,
        frames: int = 0,
    ) -> None:
        for name, value in (("total_frames", total_frames), ("eval_interval", eval_interval)):
            if not isinstance(value, int) or value < 1:
                raise ValueError(f"{name} must be a positive int; got {value!r}.")
        for name, value in (
            ("checkpoint_interval", checkpoint_interval),
            ("snapshot_interval", snapshot_interval),
            ("snapshot_start", snapshot_start),
            ("frames", frames),
        ):
            if not isinstance(value, int) or value < 0:
                raise ValueError(f"{name} must be an int >= 0; got {value!r}.")
        self.total_frames = total_frames
        self.eval_interval = eval_interval
        self.checkpoint_interval = checkpoint_interval or total_frames
        self.snapshot_interval, self.snapshot_start = snapshot_interval, snapshot_start
        self.frames = frames
        self.next_eval = self._after(frames, eval_interval)
        self.next_checkpoint = self._after(frames, self.checkpoint_interval)

    @classmethod
    def from_config(cls, cfg: Any, *, frames: int = 0) -> TrainingSchedule:
        """From the training configs' keys: ``collector.total_frames``, ``logger.eval_interval`` and
        ``checkpoint.interval`` / ``snapshot_interval`` / ``snapshot_start``."""
        return cls(
            total_frames=int(cfg.collector.total_frames),
            eval_interval=int(cfg.logger.eval_interval),
            checkpoint_interval=int(cfg.checkpoint.interval or 0),
            snapshot_interval=int(cfg.checkpoint.get("snapshot_interval", 0) or 0),
            snapshot_start=int(cfg.checkpoint.get("snapshot_start", 0) or 0),
            frames=int(frames),
        )

    @staticmethod
    def _after(frames: int, interval: int) -> int:
        return (frames // interval + 1) * interval

    def advance(self, frames: int, stop: Any = False) -> Due:
        """Moves the counter to ``frames`` (after a batch) and says what is due; ``stop`` is truthy when a stop
        was requested (e.g. a :class:`~torchrl_multicalf.training.helpers.StopRequest`)."""
        if frames < self.frames:
            raise ValueError(f"frames must not go back: {frames} after {self.frames}.")
        before, self.frames = self.frames, frames
        finished = frames >= self.total_frames
        evaluate = frames >= self.next_eval or finished
        checkpoint = frames >= self.next_checkpoint or finished or bool(stop)
        if frames >= self.next_eval:
            self.next_eval = self._after(frames, self.eval_interval)
        if frames >= self.next_checkpoint:
            self.next_checkpoint = self._after(frames, self.checkpoint_interval)
        snapshot = snapshot_due(before, frames, interval=self.snapshot_interval, start=self.snapshot_start)
        return Due(evaluate, snapshot, checkpoint, finished, bool(stop))
