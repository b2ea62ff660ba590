"""TrainingLoop and Resume: the schedule's points, the checkpoint it writes, stop requests, resumed counters."""

from __future__ import annotations

import os
import signal

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.record.loggers import CSVLogger

from torchrl_multicalf.agents.checkpoint import CheckpointError, read_checkpoint, save_checkpoint
from torchrl_multicalf.testing import ConstantActor, MockEnv
from torchrl_multicalf.training.loop import Resume, TrainingLoop
from torchrl_multicalf.training.schedule import TrainingSchedule


class Counting:
    """A learner that records what the loop gives it."""

    algo = "td3"

    def __init__(self, stop_after: int | None = None) -> None:
        self.updates, self.frames_seen, self.stop_after = 0, [], stop_after

    def learn(self, batch, frames):
        self.updates += 1
        self.frames_seen.append(frames)
        if self.stop_after is not None and self.updates == self.stop_after:
            os.kill(os.getpid(), signal.SIGINT)  # what Ctrl-C sends
        return {"train/frames": float(frames)}

    def eval_policy(self):
        return ConstantActor([0.5])

    def checkpoint_fields(self):
        return {
            "obs_dim": 1,
            "action_low": torch.tensor([0.0]),
            "action_high": torch.tensor([1.0]),
            "network": {"hidden_sizes": [4], "activation": "relu"},
            "weights": {"actor": {"w": torch.tensor([float(self.updates)])}},
        }

    def train_state(self, *, full):
        return {"full": full}


def make_loop(
    tmp_path, learner, *, total=12, frames=0, eval_interval=8, snapshot_interval=0, logger=None, scalars=None
):
    collector = Collector(
        MockEnv([3]),
        ConstantActor([0.5]),
        frames_per_batch=4,
        total_frames=total - frames,
        auto_register_policy_transforms=False,
    )
    schedule = TrainingSchedule(
        total_frames=total,
        eval_interval=eval_interval,
        checkpoint_interval=0,
        snapshot_interval=snapshot_interval,
        frames=frames,
    )
    return TrainingLoop(
        collector,
        learner,
        env_id="mock",
        config={"seed": 1},
        schedule=schedule,
        eval_env=MockEnv([2, 2]),
        max_steps=3,
        checkpoint_path=tmp_path / "td3.pt",
        snapshot_dir=tmp_path / "snapshots",
        logger=logger,
        frames=frames,
        scalars=scalars,
    )


class TestTrainingLoop:
    def test_learns_every_batch_and_evaluates_at_the_points(self, tmp_path):
        learner = Counting()
        loop = make_loop(tmp_path, learner)
        assert loop.run() == 12
        assert learner.frames_seen == [4, 8, 12]
        # the mock env's episodes of 2 steps, reward 0.5 (the action) per step
        assert loop.eval_history == [[8, 1.0, 0.0], [12, 1.0, 0.0]]

    def test_the_final_checkpoint_holds_the_run(self, tmp_path):
        learner = Counting()
        loop = make_loop(tmp_path, learner)
        loop.run()
        ckpt = read_checkpoint(tmp_path / "td3.pt", algo="td3")
        assert ckpt["frames"] == 12 and ckpt["env_id"] == "mock" and ckpt["config"] == {"seed": 1}
        assert ckpt["weights"]["actor"]["w"].tolist() == [3.0]
        ts = ckpt["train_state"]
        assert ts["full"] is True and ts["updates"] == 3 and ts["logger"] is None
        assert ts["eval_history"] == [[8, 1.0, 0.0], [12, 1.0, 0.0]]
        assert {"torch_cpu", "numpy", "python"} <= set(ts["rng"])

    def test_snapshots_are_weights_only(self, tmp_path):
        loop = make_loop(tmp_path, Counting(), snapshot_interval=8)
        loop.run()
        assert sorted(os.listdir(tmp_path / "snapshots")) == ["td3_00000008.pt"]
        snap = read_checkpoint(tmp_path / "snapshots" / "td3_00000008.pt", algo="td3")
        assert "train_state" not in snap and snap["weights"]["actor"]["w"].tolist() == [2.0]

    def test_a_stop_request_checkpoints_after_the_batch_and_leaves(self, tmp_path):
        learner = Counting(stop_after=1)
        loop = make_loop(tmp_path, learner, eval_interval=100)
        before = signal.getsignal(signal.SIGINT)
        assert loop.run() == 4
        assert learner.frames_seen == [4]
        ckpt = read_checkpoint(tmp_path / "td3.pt", algo="td3")
        assert ckpt["frames"] == 4 and ckpt["train_state"]["updates"] == 1
        assert signal.getsignal(signal.SIGINT) is before  # the handler it found is put back

    def test_a_resumed_loop_counts_on(self, tmp_path):
        learner = Counting()
        loop = make_loop(tmp_path, learner, frames=4)
        assert loop.run() == 12
        assert learner.frames_seen == [8, 12]

    def test_logs_and_reports(self, tmp_path):
        logger = CSVLogger("exp", log_dir=str(tmp_path))
        scalars = tmp_path / "exp" / "scalars"
        loop = make_loop(tmp_path, Counting(), logger=logger, scalars=scalars)
        loop.run()
        assert {"train/frames.csv", "eval/reward.csv", "time/fps.csv"} <= {
            p.relative_to(scalars).as_posix() for p in scalars.rglob("*.csv")
        }
        report = loop.report(title="t")
        assert report.splitlines() == [
            f"run folder: {tmp_path}",
            f"final checkpoint: {tmp_path / 'td3.pt'} (12 frames)",
            "last evaluation: return 1.0 +/- 0.0 at 12 frames",
            f"learning curve: {tmp_path / 'learning_curve.png'}",
        ]
        assert (tmp_path / "learning_curve.png").is_file()


class TestResume:
    def write(self, tmp_path, **train_state):
        path = tmp_path / "td3.pt"
        payload = {"algo": "td3", "env_id": "Pendulum-v1", "frames": 800, "obs_dim": 3, "action_low": 0.0}
        payload.update(action_high=0.0, network={}, weights={})
        if train_state:
            payload["train_state"] = train_state
        save_checkpoint(path, payload)
        return path

    def test_reads_the_counters(self, tmp_path):
        path = self.write(tmp_path, updates=80)
        r = Resume.read(path, algo="td3", env_id="Pendulum-v1")
        assert (r.frames, r.updates, r.eval_history, r.run_dir) == (800, 80, [], tmp_path.resolve())

    def test_restore_rng_puts_the_states_back(self, tmp_path):
        from torchrl_multicalf.agents.checkpoint import rng_state

        state = rng_state()
        expected = torch.rand(3)
        r = Resume.read(self.write(tmp_path, updates=1, rng=state), algo="td3", env_id="Pendulum-v1")
        torch.rand(5)
        r.restore_rng()
        assert torch.equal(torch.rand(3), expected)

    def test_weights_only_is_refused(self, tmp_path):
        with pytest.raises(CheckpointError, match="is a weights-only checkpoint"):
            Resume.read(self.write(tmp_path), algo="td3", env_id="Pendulum-v1")

    def test_other_algorithm_is_refused(self, tmp_path):
        with pytest.raises(CheckpointError, match="ppo"):
            Resume.read(self.write(tmp_path, updates=1), algo="ppo", env_id="Pendulum-v1")

    def test_buffer_folder_is_refused(self, tmp_path):
        with pytest.raises(CheckpointError, match=r"points at a replay-buffer folder \('rb'\)"):
            Resume.read(self.write(tmp_path, updates=1, buffer_dir="rb"), algo="td3", env_id="Pendulum-v1")
