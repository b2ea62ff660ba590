"""Smoke runs, resume and checkpoint loading of the TD3 and PPO training scripts (Hopper-v5)."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.agents.checkpoint import read_checkpoint
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env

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
]


@pytest.fixture(scope="module")
def td3_runs(tmp_path_factory, script_runner):
    root = tmp_path_factory.mktemp("td3")
    script_runner(
        "train_td3.py", *TD3_TINY, "collector.total_frames=200", "checkpoint.interval=100", f"hydra.run.dir={root}/a"
    )
    script_runner(
        "train_td3.py",
        *TD3_TINY,
        "collector.total_frames=400",
        f"checkpoint.resume={root}/a/td3.pt",
        f"hydra.run.dir={root}/b",
    )
    return root


@pytest.fixture(scope="module")
def ppo_runs(tmp_path_factory, script_runner):
    root = tmp_path_factory.mktemp("ppo")
    script_runner(
        "train_ppo.py", *PPO_TINY, "collector.total_frames=256", "checkpoint.interval=128", f"hydra.run.dir={root}/a"
    )
    script_runner(
        "train_ppo.py",
        *PPO_TINY,
        "collector.total_frames=512",
        f"checkpoint.resume={root}/a/ppo.pt",
        f"hydra.run.dir={root}/b",
    )
    return root


class TestTrainTD3:
    def test_outputs(self, td3_runs):
        run = td3_runs / "a"
        assert (run / "learning_curve.png").is_file()
        assert (run / "td3_Hopper-v5" / "scalars" / "eval" / "reward.csv").is_file()
        payload = read_checkpoint(run / "td3.pt", algo="td3")
        assert payload["frames"] == 200
        assert payload["env_id"] == "Hopper-v5"
        assert payload["config"]["optim"]["batch_size"] == 16
        assert set(payload["versions"]) == {"torch", "torchrl", "tensordict", "gymnasium", "torchrl_multicalf"}
        assert payload["train_state"]["updates"] == 200  # 100 updates per batch once 100 frames are in

    def test_resume_continues(self, td3_runs):
        a = read_checkpoint(td3_runs / "a" / "td3.pt")
        b = read_checkpoint(td3_runs / "b" / "td3.pt")
        assert b["frames"] == 400
        assert b["train_state"]["updates"] == a["train_state"]["updates"] + 200
        # Adam's step counters continued from the checkpoint instead of restarting
        step_a = next(iter(a["train_state"]["opt_critic"]["state"].values()))["step"]
        step_b = next(iter(b["train_state"]["opt_critic"]["state"].values()))["step"]
        assert int(step_b) == int(step_a) + 200
        # evaluation history carries over (evals at 200 in run a; 200 and 400 after resuming)
        assert [int(e[0]) for e in b["train_state"]["eval_history"]] == [200, 400]

    def test_load_td3_plugs_into_multicalf(self, td3_runs, ppo_runs):
        actor, value = load_td3(td3_runs / "b" / "td3.pt")
        alt_actor, alt_value = load_ppo(ppo_runs / "b" / "ppo.pt")
        policy = MultiCALFModule(actor, value, alt_actor, alt_value)
        env = make_gym_env(
            "Hopper-v5", num_envs=2, max_episode_steps=10, seed=0, extra_transforms=[policy.make_tensordict_primer()]
        )
        with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
            ro = env.rollout(10, policy, break_when_any_done=False)
        assert ro["action"].shape == (2, 10, 3)
        assert bool(torch.isfinite(ro["multicalf", "value_base"]).all())
        assert ro["multicalf", "step"][0].flatten().tolist()[:3] == [0, 1, 2]


class TestTrainPPO:
    def test_outputs(self, ppo_runs):
        payload = read_checkpoint(ppo_runs / "a" / "ppo.pt", algo="ppo")
        assert payload["frames"] == 256
        assert payload["obs_norm"]["loc"].shape == (11,)
        assert bool((payload["obs_norm"]["scale"] > 0).all())
        assert (ppo_runs / "a" / "learning_curve.png").is_file()

    def test_resume_continues(self, ppo_runs):
        a = read_checkpoint(ppo_runs / "a" / "ppo.pt")
        b = read_checkpoint(ppo_runs / "b" / "ppo.pt")
        assert b["frames"] == 512
        assert b["train_state"]["updates"] == 2 * a["train_state"]["updates"]
        # VecNorm statistics continued: the observation count kept growing
        count_a = a["train_state"]["vecnorm"]["_extra_state"]["observation_count"]
        count_b = b["train_state"]["vecnorm"]["_extra_state"]["observation_count"]
        assert float(count_b.max()) > float(count_a.max())

    def test_load_ppo_normalises_raw_observations(self, ppo_runs):
        payload = read_checkpoint(ppo_runs / "b" / "ppo.pt")
        actor, value = load_ppo(ppo_runs / "b" / "ppo.pt")
        assert value.out_keys == ["state_value"]
        from tensordict import TensorDict

        obs = payload["obs_norm"]["loc"] + 3 * payload["obs_norm"]["scale"]
        td = TensorDict(observation=obs.unsqueeze(0), batch_size=[1])
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = actor(td.clone())
        assert torch.allclose(out["observation_normalized"], torch.full((1, 11), 3.0), atol=1e-5)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            again = actor(td.clone())
        assert torch.equal(out["action"], again["action"])  # deterministic under DETERMINISTIC


def test_wrong_algo_for_loader(td3_runs):
    from torchrl_multicalf.agents.checkpoint import CheckpointError

    with pytest.raises(CheckpointError, match="holds a 'td3' agent; expected 'ppo'"):
        load_ppo(td3_runs / "a" / "td3.pt")
