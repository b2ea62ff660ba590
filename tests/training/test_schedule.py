"""TrainingSchedule: evaluation, checkpoint and snapshot points, the end, stops and resumed runs."""

from __future__ import annotations

import pytest
from omegaconf import OmegaConf

from torchrl_multicalf.training.schedule import Due, TrainingSchedule


def run(schedule, points, stop_at=None):
    return {f: schedule.advance(f, stop=f == stop_at) for f in points}


def test_points_over_a_run():
    s = TrainingSchedule(
        total_frames=1000, eval_interval=250, checkpoint_interval=500, snapshot_interval=200, snapshot_start=400
    )
    due = run(s, range(100, 1001, 100))
    assert [f for f, d in due.items() if d.evaluate] == [300, 500, 800, 1000]
    assert [f for f, d in due.items() if d.checkpoint] == [500, 1000]
    assert [f for f, d in due.items() if d.snapshot] == [400, 600, 800, 1000]
    assert [f for f, d in due.items() if d.finished] == [1000]
    assert not any(d.stop for d in due.values())


def test_a_batch_crossing_several_points_is_due_once_and_the_next_point_follows():
    s = TrainingSchedule(total_frames=10_000, eval_interval=100, checkpoint_interval=100)
    assert s.advance(350) == Due(evaluate=True, snapshot=False, checkpoint=True, finished=False, stop=False)
    assert (s.next_eval, s.next_checkpoint) == (400, 400)
    assert not s.advance(399).evaluate and s.advance(400).evaluate


def test_stop_forces_a_checkpoint_only():
    s = TrainingSchedule(total_frames=1000, eval_interval=500, checkpoint_interval=0)
    due = run(s, [100, 200, 300], stop_at=200)
    assert [f for f, d in due.items() if d.checkpoint] == [200]
    assert due[200].stop and not due[200].evaluate and not due[300].stop


def test_checkpoint_interval_zero_means_only_at_the_end():
    s = TrainingSchedule(total_frames=600, eval_interval=1000, checkpoint_interval=0)
    due = run(s, [200, 400, 600])
    assert [f for f, d in due.items() if d.checkpoint] == [600]
    assert [f for f, d in due.items() if d.evaluate] == [600]  # the end always evaluates


def test_resumed_run_continues_the_points():
    s = TrainingSchedule(total_frames=1000, eval_interval=300, checkpoint_interval=400, frames=450)
    assert (s.next_eval, s.next_checkpoint) == (600, 800)
    due = run(s, [500, 600, 700, 800])
    assert [f for f, d in due.items() if d.evaluate] == [600]
    assert [f for f, d in due.items() if d.checkpoint] == [800]


def test_from_config_reads_the_training_keys():
    cfg = OmegaConf.create(
        {
            "collector": {"total_frames": 900},
            "logger": {"eval_interval": 300},
            "checkpoint": {"interval": 0, "snapshot_interval": 100, "snapshot_start": 200},
        }
    )
    s = TrainingSchedule.from_config(cfg, frames=250)
    assert (s.total_frames, s.checkpoint_interval, s.next_eval, s.next_checkpoint) == (900, 900, 300, 900)
    assert s.advance(300).snapshot and not s.advance(350).snapshot


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"total_frames": 0}, "total_frames must be a positive int; got 0"),
        ({"eval_interval": -1}, "eval_interval must be a positive int; got -1"),
        ({"checkpoint_interval": -5}, "checkpoint_interval must be an int >= 0; got -5"),
        ({"frames": 1.5}, "frames must be an int >= 0; got 1.5"),
    ],
)
def test_bad_arguments(kwargs, message):
    base = {"total_frames": 100, "eval_interval": 10, "checkpoint_interval": 10}
    with pytest.raises(ValueError, match=message):
        TrainingSchedule(**{**base, **kwargs})


def test_frames_cannot_go_back():
    s = TrainingSchedule(total_frames=100, eval_interval=10, checkpoint_interval=10)
    s.advance(50)
    with pytest.raises(ValueError, match="frames must not go back: 40 after 50"):
        s.advance(40)
