"""Interrupts, resume in place, and checkpoints that must not be trusted (training scripts, Hopper-v5)."""

from __future__ import annotations

import os
import pickle
import signal
import subprocess
import sys
import time

import pytest
import torch
from tensordict import TensorDict

from torchrl_multicalf.agents.checkpoint import read_checkpoint, save_checkpoint
from torchrl_multicalf.training.helpers import _read_scalar_csv

from .conftest import ROOT
from .test_train_scripts import PPO_SINGLE, PPO_TINY, TD3_TINY

pytestmark = pytest.mark.mujoco


def launch(script, *overrides, new_session=False):
    env = {**os.environ, "RL_WARNINGS": "0", "HYDRA_FULL_ERROR": "1"}
    return subprocess.Popen(
        [sys.executable, str(ROOT / "scripts" / script), *overrides],
        cwd=ROOT,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=new_session,  # its own process group, as a terminal's foreground job has
    )


def run(script, *overrides, check=True):
    proc = launch(script, *overrides)
    out, err = proc.communicate(timeout=600)
    if check and proc.returncode != 0:
        raise AssertionError(f"{script} failed ({proc.returncode}):\n{out[-2000:]}\n{err[-4000:]}")
    return proc.returncode, out, err


def interrupt_when_logging(proc, csv, sig, *, group=False):
    """Send ``sig`` once ``csv`` exists: to ``proc`` alone, or (``group``) to its whole process group, as a
    terminal's Ctrl-C does (the collector's worker processes receive it too)."""
    deadline = time.time() + 300
    while not csv.is_file():
        assert proc.poll() is None, proc.communicate()
        assert time.time() < deadline, "training never logged"
        time.sleep(0.2)
    if group:
        os.killpg(os.getpgid(proc.pid), sig)
    else:
        proc.send_signal(sig)
    return proc.communicate(timeout=300)


@pytest.mark.parametrize(
    ("script", "overrides", "per_batch"),
    [
        # conf/ppo.yaml's default collection: a MultiSyncCollector of 2 worker processes
        ("train_ppo.py", [*PPO_TINY, "env.normalizer=policy", "collector.workers=2"], 128),
        ("train_td3.py", TD3_TINY, 100),
        # ParallelEnv workers (make_gym_env's batch_mode=parallel) are in the process group too
        ("train_td3.py", [*TD3_TINY, "env.num_envs=2", "env.batch_mode=parallel"], 100),
    ],
    ids=["ppo_workers", "td3", "td3_parallel_env"],
)
def test_ctrl_c_to_the_process_group_saves_a_checkpoint(tmp_path, script, overrides, per_batch):
    run_dir = tmp_path / "run"
    algo = script.removeprefix("train_").removesuffix(".py")
    proc = launch(
        script,
        *overrides,
        "collector.total_frames=100000",
        "checkpoint.interval=0",
        f"hydra.run.dir={run_dir}",
        new_session=True,
    )
    csv = run_dir / f"{algo}_Hopper-v5" / "scalars" / "time" / "fps.csv"
    out, err = interrupt_when_logging(proc, csv, signal.SIGINT, group=True)
    assert proc.returncode == 0, err[-3000:]
    assert "Traceback" not in err and "At least one process failed" not in err
    assert "SIGINT: stopped at" in out
    frames = read_checkpoint(run_dir / f"{algo}.pt")["frames"]
    assert 0 < frames < 100000 and frames % per_batch == 0
    assert (run_dir / "learning_curve.png").is_file()


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT])
def test_td3_signal_saves_a_checkpoint_and_resume_continues_its_logs(tmp_path, sig):
    run_dir = tmp_path / "run"
    proc = launch(
        "train_td3.py", *TD3_TINY, "collector.total_frames=100000", "checkpoint.interval=0", f"hydra.run.dir={run_dir}"
    )
    out, err = interrupt_when_logging(proc, run_dir / "td3_Hopper-v5" / "scalars" / "time" / "fps.csv", sig)
    assert proc.returncode == 0, err[-3000:]
    assert "Traceback" not in err
    assert f"{signal.Signals(sig).name}: stopped at" in out
    stopped = read_checkpoint(run_dir / "td3.pt")
    frames = stopped["frames"]
    assert 0 < frames < 100000 and frames % 100 == 0
    assert stopped["train_state"]["replay"]["len"] == frames
    if sig == signal.SIGINT:
        return  # what a resume reads does not depend on the signal that stopped the run: resumed once, below
    # resume from another launch folder: logs, checkpoint and the buffer continue in the run's own folder
    run(
        "train_td3.py",
        *TD3_TINY,
        f"collector.total_frames={frames + 200}",
        f"checkpoint.resume={run_dir}/td3.pt",
        f"hydra.run.dir={tmp_path / 'other'}",
    )
    resumed = read_checkpoint(run_dir / "td3.pt")
    assert resumed["frames"] == frames + 200
    # the resume left no run folder of its own: its job log and Hydra's record joined the original folder
    assert not (tmp_path / "other").exists()
    assert (run_dir / ".hydra" / "resumed_other" / "overrides.yaml").is_file()
    log = (run_dir / "train_td3.log").read_text()
    assert f"final checkpoint: {run_dir}/td3.pt ({frames + 200} frames)" in log
    assert resumed["train_state"]["replay"]["len"] == frames + 200
    steps, _ = _read_scalar_csv(run_dir / "td3_Hopper-v5" / "scalars" / "time" / "fps.csv")
    assert steps == [float(f) for f in range(100, frames + 201, 100)]
    assert not (tmp_path / "other" / "td3_Hopper-v5").exists()


def test_ppo_sigterm_saves_a_checkpoint(tmp_path):
    run_dir = tmp_path / "run"
    proc = launch(
        "train_ppo.py",
        *PPO_SINGLE,
        "collector.total_frames=100000",
        "checkpoint.interval=0",
        f"hydra.run.dir={run_dir}",
    )
    _, err = interrupt_when_logging(proc, run_dir / "ppo_Hopper-v5" / "scalars" / "time" / "fps.csv", signal.SIGTERM)
    assert proc.returncode == 0, err[-3000:]
    assert "Traceback" not in err
    frames = read_checkpoint(run_dir / "ppo.pt")["frames"]
    assert 0 < frames < 100000 and frames % 128 == 0


class _Payload:
    """Unpickling this creates a file: the proof that a checkpoint made us run code."""

    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):
        return (open, (self.marker, "w"))


@pytest.fixture(scope="module")
def td3_checkpoint(tmp_path_factory):
    root = tmp_path_factory.mktemp("td3ckpt")
    run("train_td3.py", *TD3_TINY, "collector.total_frames=200", f"hydra.run.dir={root}")
    return root / "td3.pt"


def test_checkpoint_pointing_at_a_buffer_folder_is_refused_and_runs_nothing(tmp_path, td3_checkpoint):
    marker = tmp_path / "pwned"
    evil = tmp_path / "evil_buffer"
    evil.mkdir()
    with open(evil / "prefetch.pkl", "wb") as f:
        pickle.dump(_Payload(str(marker)), f)
    payload = torch.load(td3_checkpoint, weights_only=True)
    payload["train_state"]["buffer_dir"] = str(evil)
    payload.pop("format"), payload.pop("format_version")
    tampered = save_checkpoint(tmp_path / "run" / "td3.pt", payload)
    code, _, err = run(
        "train_td3.py", *TD3_TINY, "collector.total_frames=400", f"checkpoint.resume={tampered}", check=False
    )
    assert code != 0
    assert "points at a replay-buffer folder" in err and "does not load buffers from paths" in err
    assert not marker.exists()


def test_td3_checkpoint_holds_the_collected_rows_not_the_capacity(tmp_path):
    # a 1M-row replay storage (conf/td3.yaml's optim.buffer_size) with 200 frames in it: the checkpoint stores 200 rows
    run(
        "train_td3.py",
        *TD3_TINY,
        "optim.buffer_size=1000000",
        "collector.total_frames=200",
        f"hydra.run.dir={tmp_path}",
    )
    replay = torch.load(tmp_path / "td3.pt", weights_only=True)["train_state"]["replay"]
    assert replay["len"] == 200
    flat = TensorDict(replay["data"]).flatten_keys()
    assert {"observation", "next.observation", "action"} <= set(flat.keys())
    for key, tensor in flat.items():
        assert tensor.shape[0] == 200, key
        # what torch.save wrote behind the tensor: its own rows, not the 1M-row storage it was sliced from
        assert tensor.untyped_storage().nbytes() == tensor.numel() * tensor.element_size(), key
    assert flat["observation"].untyped_storage().nbytes() == 200 * 11 * 4
    assert (tmp_path / "td3.pt").stat().st_size < 2**20  # 142 MB before (observations alone 44,000,000 bytes)


@pytest.mark.parametrize("script", ["train_td3.py", "train_ppo.py"])
def test_resuming_a_shipped_weights_only_checkpoint_says_so(tmp_path, script):
    algo = script.removeprefix("train_").removesuffix(".py")
    shipped = "checkpoints/hopper-v5/td3.pt" if algo == "td3" else "checkpoints/hopper-v5/ladder/ppo_s1_00100352.pt"
    code, _, err = run(
        script,
        *(TD3_TINY if algo == "td3" else PPO_SINGLE),
        "collector.total_frames=2000000",
        f"checkpoint.resume={shipped}",
        f"hydra.run.dir={tmp_path / 'run'}",
        check=False,
    )
    assert code != 0
    assert f"checkpoint '{ROOT / shipped}' is a weights-only checkpoint (a release checkpoint from checkpoints/" in err
    assert "Load it for evaluation (load_td3/load_ppo, scripts/evaluate.py)" in err
    assert "td3_hopper_resume" not in err  # the build machine's buffer folder the shipped td3.pt used to name
    assert not (tmp_path / "run").exists()  # the failed launch left no empty run folder


def test_resume_on_another_env_is_refused_with_both_names(tmp_path, td3_checkpoint):
    code, _, err = run(
        "train_td3.py",
        *TD3_TINY,
        "env.name=Walker2d-v5",
        "collector.total_frames=400",
        f"checkpoint.resume={td3_checkpoint}",
        f"hydra.run.dir={tmp_path}",
        check=False,
    )
    assert code != 0
    assert "was trained on 'Hopper-v5'; this run is on 'Walker2d-v5'" in err


PENDULUM_TINY = [opt for opt in TD3_TINY if not opt.startswith("collector.init_random_frames")] + [
    "env.name=Pendulum-v1",
    "collector.init_random_frames=100",
    "collector.total_frames=300",
]


def test_resume_restores_the_runs_settings(tmp_path):
    # the first run's settings (Pendulum, 100 random frames, 16-16 networks) come back without being repeated; only
    # the key given on the resume's command line changes, and the log says so
    first = tmp_path / "first"
    run("train_td3.py", *PENDULUM_TINY, f"hydra.run.dir={first}")
    before = read_checkpoint(first / "td3.pt")
    _, out, err = run(
        "train_td3.py",
        f"checkpoint.resume={first}/td3.pt",
        "collector.total_frames=500",
        "optim.compile_update=false",
        f"hydra.run.dir={tmp_path / 'second'}",
    )
    after = read_checkpoint(first / "td3.pt")
    assert after["frames"] == 500 and after["config"]["env"]["name"] == "Pendulum-v1"
    assert after["config"]["collector"]["init_random_frames"] == 100  # not the default 25,000
    assert after["config"]["network"]["hidden_sizes"] == [16, 16]
    assert after["train_state"]["updates"] > before["train_state"]["updates"]  # it learned (no new warm-up)
    assert "changed on the command line: collector.total_frames: 300 -> 500" in out + err


def test_resume_with_other_networks_names_the_key(tmp_path):
    first = tmp_path / "first"
    run("train_td3.py", *PENDULUM_TINY, f"hydra.run.dir={first}")
    code, _, err = run(
        "train_td3.py",
        f"checkpoint.resume={first}/td3.pt",
        "collector.total_frames=500",
        "network.hidden_sizes=[32,32]",
        f"hydra.run.dir={tmp_path / 'second'}",
        check=False,
    )
    assert code != 0
    assert "network.hidden_sizes=[32, 32] differs from the resumed checkpoint's [16, 16]" in err
    assert "TensorDict(" not in err  # the key, not a printed TensorDict
