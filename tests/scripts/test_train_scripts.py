"""Smoke runs, resume and checkpoint loading of the TD3 and PPO training scripts (Hopper-v5)."""

from __future__ import annotations

import csv
import math
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.agents.checkpoint import CheckpointError, read_checkpoint
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env

from .conftest import train_and_resume

pytestmark = pytest.mark.mujoco

TD3_TINY = [
    "collector.init_random_frames=100",
    "collector.frames_per_batch=100",
    "optim.batch_size=16",
    "optim.buffer_size=2000",
    "logger.eval_interval=200",
    "logger.eval_episodes=2",
    "env.max_episode_steps=40",
    "network.hidden_sizes=[16,16]",
    "logger.progress_bar=false",
    # eager (conf/td3.yaml compiles the critic step, td3_guarded.yaml captures both with Dynamo; those runs are
    # tests/scripts/test_train_compiled.py and the guarded-training tests)
    "optim.compile_update=false",
]
PPO_TINY = [
    "collector.frames_per_batch=128",
    "loss.mini_batch_size=32",
    "loss.ppo_epochs=2",
    "logger.eval_interval=256",
    "logger.eval_episodes=2",
    "env.max_episode_steps=40",
    "network.hidden_sizes=[16,16]",
    "logger.progress_bar=false",
    # eager (conf/ppo.yaml compiles both; the compiled runs are tests/scripts/test_train_compiled.py)
    "collector.compile_policy=false",
    "optim.compile_update=false",
]
# the single-process path with VecNorm on the env (conf/ppo.yaml's default is the policy normaliser and 2 workers,
# tests/scripts/test_train_ppo_workers.py)
PPO_SINGLE = [*PPO_TINY, "env.normalizer=env", "collector.workers=1"]
PPO_LR = 3.0e-4  # optim.lr in conf/ppo.yaml, annealed linearly to 0 over the run's updates


def scalars(run: Path, exp_name: str, name: str) -> list[tuple[int, float]]:
    """The rows TorchRL's CSV logger wrote for one scalar: ``(frames, value)``."""
    with open(run / exp_name / "scalars" / f"{name}.csv") as f:
        return [(int(step), float(value)) for step, value in csv.reader(f)]


def assert_same_tensors(a: dict, b: dict) -> None:
    """Two nested dicts of tensors (checkpoint weights, state dicts) hold the same keys and equal tensors."""
    flat_a, flat_b = TensorDict(a).flatten_keys(), TensorDict(b).flatten_keys()
    assert set(flat_a.keys()) == set(flat_b.keys())
    for key in flat_a.keys():
        assert torch.equal(flat_a[key], flat_b[key]), key


@pytest.fixture(scope="module")
def td3_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("td3")
    return train_and_resume(
        "train_td3.py", *TD3_TINY, root=root, frames=200, then=400, first=("checkpoint.interval=100",)
    )


@pytest.fixture(scope="module")
def ppo_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("ppo")
    return train_and_resume(
        "train_ppo.py", *PPO_SINGLE, root=root, frames=256, then=512, first=("checkpoint.interval=128",)
    )


class TestTrainTD3:
    def test_outputs(self, td3_runs):
        run = td3_runs / "a"
        assert (run / "learning_curve.png").is_file()
        payload = read_checkpoint(run / "td3.pt", algo="td3")
        assert payload["frames"] == 200
        assert payload["env_id"] == "Hopper-v5"
        assert (payload["obs_dim"], payload["action_low"].tolist()) == (11, [-1.0, -1.0, -1.0])
        assert payload["config"]["optim"]["batch_size"] == 16
        assert set(payload["versions"]) == {"torch", "torchrl", "tensordict", "gymnasium", "torchrl_multicalf"}
        assert payload["train_state"]["updates"] == 200  # 100 updates per batch once 100 frames are in
        # optim.fused=true (conf/td3.yaml): both optimisers run torch's fused Adam
        for name in ("opt_actor", "opt_critic"):
            assert [g["fused"] for g in payload["train_state"][name]["param_groups"]] == [True]

    def test_csv_logs(self, td3_runs):
        run, exp = td3_runs / "a", "td3_Hopper-v5"
        # one row per collected batch of 100 frames; one evaluation, at 200 frames (eval_interval)
        assert [step for step, _ in scalars(run, exp, "train/q_loss")] == [100, 200]
        for key in ("time/fps", "time/collect", "time/train"):
            assert [step for step, _ in scalars(run, exp, key)] == [100, 200]
            assert all(seconds > 0 for _, seconds in scalars(run, exp, key))
        ((step, reward),) = scalars(run, exp, "eval/reward")
        assert step == 200 and math.isfinite(reward)
        ((_, length),) = scalars(run, exp, "eval/episode_length")
        # a mean over 2 evaluation episodes that depends on the policy: at least one step, and no more than
        # env.max_episode_steps=40 (here 39.5 on 2026-12-21, one episode cut at the horizon): above 40, the
        # evaluation env ignored the horizon
        assert 1 <= length <= 40
        # the checkpoint's evaluation history is what the logger wrote
        history = read_checkpoint(run / "td3.pt")["train_state"]["eval_history"]
        assert history == [[200, reward, scalars(run, exp, "eval/reward_std")[0][1]]]

    def test_resume_continues(self, td3_runs):
        a = read_checkpoint(td3_runs / "a" / "td3.pt")
        b = read_checkpoint(td3_runs / "b" / "td3.pt")
        assert b["frames"] == 400
        assert b["train_state"]["updates"] == a["train_state"]["updates"] + 200 == 400
        # Adam's step counters continued from the checkpoint instead of restarting
        step_a = next(iter(a["train_state"]["opt_critic"]["state"].values()))["step"]
        step_b = next(iter(b["train_state"]["opt_critic"]["state"].values()))["step"]
        assert int(step_b) == int(step_a) + 200
        # evaluation history carries over (evals at 200 in run a; 200 and 400 after resuming)
        assert [int(e[0]) for e in b["train_state"]["eval_history"]] == [200, 400]
        assert b["train_state"]["eval_history"][0] == a["train_state"]["eval_history"][0]
        # the CSV logs continue in the run's folder: run a's rows, then the resumed run's, once each
        exp = "td3_Hopper-v5"
        assert [s for s, _ in scalars(td3_runs / "b", exp, "train/q_loss")] == [100, 200, 300, 400]
        eval_b = scalars(td3_runs / "b", exp, "eval/reward")
        assert [s for s, _ in eval_b] == [200, 400]
        assert eval_b[0] == scalars(td3_runs / "a", exp, "eval/reward")[0]
        assert all(math.isfinite(r) for _, r in eval_b)

    def test_bookkeeping_transforms_change_nothing_but_speed(self, td3_runs, tmp_path, script_runner):
        # run a trained on conf/td3.yaml's lean env (env.bookkeeping=false); with StepCounter/InitTracker/RewardSum
        # on the env the same run learns the same weights from a buffer that only adds the transforms' entries
        standard = tmp_path / "standard"
        script_runner(
            "train_td3.py",
            *TD3_TINY,
            "env.bookkeeping=true",
            "checkpoint.interval=100",
            "collector.total_frames=200",
            f"hydra.run.dir={standard}",
        )
        lean_ckpt, standard_ckpt = read_checkpoint(td3_runs / "a" / "td3.pt"), read_checkpoint(standard / "td3.pt")
        assert_same_tensors(lean_ckpt["weights"], standard_ckpt["weights"])
        assert_same_tensors(lean_ckpt["train_state"]["loss"], standard_ckpt["train_state"]["loss"])
        lean_buffer = TensorDict(lean_ckpt["train_state"]["replay"]["data"], batch_size=[200])
        standard_buffer = TensorDict(standard_ckpt["train_state"]["replay"]["data"], batch_size=[200])
        extra = {"step_count", "is_init", "episode_reward"}
        keys = set(lean_buffer.keys(True, True))
        assert set(standard_buffer.keys(True, True)) == keys | extra | {("next", k) for k in extra}
        for key in keys:
            assert torch.equal(lean_buffer[key], standard_buffer[key]), key
        exp = "td3_Hopper-v5"
        for key in ("train/reward", "train/episode_length", "train/q_loss"):
            assert scalars(td3_runs / "a", exp, key) == scalars(standard, exp, key)
        # a standard-env checkpoint resumes on the lean env: its buffer loses the transforms' entries, and the run
        # continues exactly as the lean run b did
        resumed = tmp_path / "resumed"
        resumed.mkdir()
        (resumed / "td3.pt").write_bytes((standard / "td3.pt").read_bytes())
        script_runner(
            "train_td3.py",
            *TD3_TINY,
            "collector.total_frames=400",
            "env.bookkeeping=false",  # a resume keeps the run's settings but the keys given here
            f"checkpoint.resume={resumed}/td3.pt",
            f"hydra.run.dir={resumed}",
        )
        b, continued = read_checkpoint(td3_runs / "b" / "td3.pt"), read_checkpoint(resumed / "td3.pt")
        assert_same_tensors(b["weights"], continued["weights"])
        assert set(TensorDict(continued["train_state"]["replay"]["data"], batch_size=[400]).keys(True, True)) == keys

    def test_lean_buffer_does_not_resume_with_the_transforms(self, td3_runs, tmp_path):
        from .conftest import script_error

        err = script_error(
            "train_td3.py",
            *TD3_TINY,
            "env.bookkeeping=true",
            "collector.total_frames=400",
            f"checkpoint.resume={td3_runs}/a/td3.pt",
            f"hydra.run.dir={tmp_path}",
        )
        assert "holds a replay buffer collected with env.bookkeeping=false" in err
        assert "resume it with env.bookkeeping=false" in err

    def test_load_td3_plugs_into_multicalf(self, td3_runs, ppo_runs):
        actor, value = load_td3(td3_runs / "b" / "td3.pt")
        alt_actor, alt_value = load_ppo(ppo_runs / "b" / "ppo.pt")
        policy = MultiCALFModule(actor, value, alt_actor, alt_value)
        env = make_gym_env(
            "Hopper-v5", num_envs=2, max_episode_steps=10, seed=0, extra_transforms=[policy.make_tensordict_primer()]
        )
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            ro = env.rollout(10, policy, break_when_any_done=False)
        use_base = ro["multicalf", "use_base"]
        # the executed action is the chosen branch's, exactly
        expected = torch.where(use_base, ro["multicalf", "action_base"], ro["multicalf", "action_alt"])
        assert torch.equal(ro["action"], expected)
        assert bool(torch.isfinite(ro["multicalf", "value_base"]).all())
        assert bool(torch.isfinite(ro["multicalf", "value_alt"]).all())
        # the per-env step restarts with each episode (InitTracker's is_init)
        starts = ro["is_init"].squeeze(-1)
        step = ro["multicalf", "step"].squeeze(-1)
        for i in range(2):
            t = 0
            for k in range(10):
                t = 0 if starts[i, k] else t + 1
                assert int(step[i, k]) == t, (i, k)


class TestTrainPPO:
    def test_outputs(self, ppo_runs):
        run = ppo_runs / "a"
        payload = read_checkpoint(run / "ppo.pt", algo="ppo")
        assert payload["frames"] == 256
        assert payload["train_state"]["updates"] == 16  # 2 batches x 2 epochs x 128 / 32 minibatches
        assert (run / "learning_curve.png").is_file()

    def test_frozen_normalisation_is_vecnorms(self, ppo_runs):
        # obs_norm freezes VecNorm's running statistics at the checkpoint: loc = sum / count,
        # scale = sqrt(max(ssq / count - loc**2, eps)), and the configured clip
        payload = read_checkpoint(ppo_runs / "a" / "ppo.pt")
        stats = payload["train_state"]["vecnorm"]["_extra_state"]
        count = stats["observation_count"]
        loc = stats["observation_sum"] / count
        scale = (stats["observation_ssq"] / count - loc**2).clamp_min(payload["config"]["env"]["vecnorm_eps"]).sqrt()
        assert torch.equal(payload["obs_norm"]["loc"], loc.float())
        assert torch.equal(payload["obs_norm"]["scale"], scale.float())
        assert payload["obs_norm"]["clip"] == 10.0

    def test_csv_logs(self, ppo_runs):
        run, exp = ppo_runs / "a", "ppo_Hopper-v5"
        # the learning rate after each batch's last update: lr * (1 - u / 16) with u = 7, then 15
        lr = scalars(run, exp, "train/lr")
        assert [s for s, _ in lr] == [128, 256]
        assert [v for _, v in lr] == pytest.approx([PPO_LR * 9 / 16, PPO_LR / 16], rel=1e-12)
        ((step, reward),) = scalars(run, exp, "eval/reward")
        assert step == 256 and math.isfinite(reward)
        for key in ("time/collect", "time/train"):  # where each batch's time went
            assert [s for s, _ in scalars(run, exp, key)] == [128, 256]
            assert all(seconds > 0 for _, seconds in scalars(run, exp, key))

    def test_bookkeeping_transforms_change_nothing_but_speed(self, ppo_runs, tmp_path, script_runner):
        # run a trained on conf/ppo.yaml's lean env (env.bookkeeping=false, episodes counted by EpisodeTracker);
        # the same run with StepCounter/InitTracker/RewardSum on the env learns the same weights and logs the same
        # episodes (the 40-step horizon cut by Gymnasium's TimeLimit in one, by StepCounter in the other)
        script_runner(
            "train_ppo.py",
            *PPO_SINGLE,
            "env.bookkeeping=true",
            "collector.total_frames=256",
            f"hydra.run.dir={tmp_path}",
        )
        lean, standard = read_checkpoint(ppo_runs / "a" / "ppo.pt"), read_checkpoint(tmp_path / "ppo.pt")
        for name in ("actor", "value"):
            assert lean["weights"][name].keys() == standard["weights"][name].keys()
            for key, tensor in lean["weights"][name].items():
                assert torch.equal(tensor, standard["weights"][name][key]), (name, key)
        assert torch.equal(lean["obs_norm"]["loc"], standard["obs_norm"]["loc"])
        exp = "ppo_Hopper-v5"
        for key in ("train/reward", "train/episode_length"):
            assert scalars(ppo_runs / "a", exp, key) == scalars(tmp_path, exp, key)
        lengths = [v for _, v in scalars(tmp_path, exp, "train/episode_length")]
        assert len(lengths) == 2 and all(1 <= v <= 40 for v in lengths)

    def test_resume_continues(self, ppo_runs):
        a = read_checkpoint(ppo_runs / "a" / "ppo.pt")
        b = read_checkpoint(ppo_runs / "b" / "ppo.pt")
        assert b["frames"] == 512
        assert (a["train_state"]["updates"], b["train_state"]["updates"]) == (16, 32)
        # VecNorm statistics continued: the observation count kept growing
        count_a = a["train_state"]["vecnorm"]["_extra_state"]["observation_count"]
        count_b = b["train_state"]["vecnorm"]["_extra_state"]["observation_count"]
        assert float(count_b.max()) > float(count_a.max())
        # the annealing continues over the resumed run's 32 updates: u = 23, then 31
        lr = scalars(ppo_runs / "b", "ppo_Hopper-v5", "train/lr")
        assert [s for s, _ in lr] == [128, 256, 384, 512]
        assert [v for _, v in lr[2:]] == pytest.approx([PPO_LR * 9 / 32, PPO_LR / 32], rel=1e-12)
        assert [int(e[0]) for e in b["train_state"]["eval_history"]] == [256, 512]

    def test_load_ppo_normalises_raw_observations(self, ppo_runs):
        payload = read_checkpoint(ppo_runs / "b" / "ppo.pt")
        actor, value = load_ppo(ppo_runs / "b" / "ppo.pt")
        assert value.out_keys == ["state_value"]
        obs = payload["obs_norm"]["loc"] + 3 * payload["obs_norm"]["scale"]
        td = TensorDict(observation=obs.unsqueeze(0), batch_size=[1])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = actor(td.clone())
        assert torch.allclose(out["observation_normalized"], torch.full((1, 11), 3.0), atol=1e-5)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            again = actor(td.clone())
        assert torch.equal(out["action"], again["action"])  # deterministic under DETERMINISTIC


def test_wrong_algo_for_loader(td3_runs):
    with pytest.raises(CheckpointError, match="holds a 'td3' agent; expected 'ppo'"):
        load_ppo(td3_runs / "a" / "td3.pt")
