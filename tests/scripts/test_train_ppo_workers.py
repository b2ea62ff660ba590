"""PPO with the normalisation in the policy (env.normalizer=policy) and a MultiSyncCollector (collector.workers=2)."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictSequential
from torchrl.collectors import MultiSyncCollector
from torchrl.envs import ExplorationType, GymEnv, InitTracker, TransformedEnv, set_exploration_type

from torchrl_multicalf.agents import make_ppo_actor
from torchrl_multicalf.agents.checkpoint import read_checkpoint
from torchrl_multicalf.agents.loaders import load_ppo
from torchrl_multicalf.agents.running_normalizer import RunningObservationNormalizer
from torchrl_multicalf.compile import compile_settings

from .conftest import train_and_resume
from .test_train_scripts import PPO_SINGLE, PPO_TINY, scalars

WORKERS = ["env.normalizer=policy", "collector.workers=2"]


def pendulum():
    return TransformedEnv(GymEnv("Pendulum-v1"), InitTracker())


@pytest.mark.parametrize("compiled", [False, True], ids=["eager", "compile_policy"])
def test_workers_normalise_with_the_statistics_the_trainer_sent(compiled):
    # the trainer's loop in miniature: each batch must be normalised with the statistics folded in before it
    # (collector.compile_policy=true: the workers' compiled copies read the statistics sent to them)
    torch.manual_seed(0)
    norm = RunningObservationNormalizer(3, decay=1.0, clip=None)
    actor = make_ppo_actor(3, pendulum().action_spec_unbatched, hidden_sizes=(8,), observation_key=norm.out_keys[0])
    collector = MultiSyncCollector(
        [pendulum, pendulum],
        TensorDictSequential(norm, actor),
        frames_per_batch=40,
        total_frames=160,
        cat_results="stack",
        compile_policy=compile_settings() if compiled else False,
    )
    collector.set_seed(0)
    locs = []
    try:
        for batch in collector:
            assert batch.shape == (2, 20)
            torch.testing.assert_close(batch["observation_normalized"], norm.normalize(batch["observation"]))
            locs.append(norm.loc.clone())
            norm.update(batch["observation"])
            collector.update_policy_weights_()
    finally:
        collector.shutdown()
    assert len(locs) == 4 and locs[0].tolist() == [0.0, 0.0, 0.0] and not torch.equal(locs[1], locs[0])


@pytest.fixture(scope="module")
def worker_runs(tmp_path_factory):
    root = tmp_path_factory.mktemp("ppo_workers")
    return train_and_resume("train_ppo.py", *PPO_TINY, *WORKERS, root=root, frames=256, then=512)


class TestPolicyNormalizerWithWorkers:
    def test_checkpoint_ships_the_running_statistics(self, worker_runs):
        payload = read_checkpoint(worker_runs / "a" / "ppo.pt", algo="ppo")
        assert payload["frames"] == 256 and payload["train_state"]["updates"] == 16
        stats = payload["train_state"]["normalizer"]
        assert payload["train_state"]["vecnorm"] is None
        # 2 batches of 128 frames (2 workers x 64 steps) folded in, decay 0.99999
        expected_count = sum(2 * 0.99999**k for k in range(128))
        assert stats["count"].item() == pytest.approx(expected_count, rel=1e-12)
        assert torch.equal(payload["obs_norm"]["loc"], stats["loc"]) and torch.equal(
            payload["obs_norm"]["scale"], stats["scale"]
        )
        loc = (stats["sum"] / stats["count"]).float()
        torch.testing.assert_close(stats["loc"], loc)

    def test_resume_continues_the_statistics(self, worker_runs):
        a = read_checkpoint(worker_runs / "a" / "ppo.pt")
        b = read_checkpoint(worker_runs / "b" / "ppo.pt")
        assert (b["frames"], b["train_state"]["updates"]) == (512, 32)
        expected = sum(2 * 0.99999**k for k in range(256))
        assert b["train_state"]["normalizer"]["count"].item() == pytest.approx(expected, rel=1e-12)
        assert a["train_state"]["normalizer"]["count"].item() < expected
        assert [s for s, _ in scalars(worker_runs / "b", "ppo_Hopper-v5", "train/lr")] == [128, 256, 384, 512]

    def test_load_ppo_reads_raw_observations(self, worker_runs):
        payload = read_checkpoint(worker_runs / "b" / "ppo.pt")
        actor, value = load_ppo(worker_runs / "b" / "ppo.pt")
        obs = payload["obs_norm"]["loc"] + 2 * payload["obs_norm"]["scale"]
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            out = value(actor(TensorDict(observation=obs.unsqueeze(0), batch_size=[1])))
        torch.testing.assert_close(out["observation_normalized"], torch.full((1, 11), 2.0))
        assert out["action"].shape == (1, 3) and out["state_value"].shape == (1, 1)


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["env.normalizer=env", "collector.workers=2"], "collector.workers=2 needs env.normalizer=policy"),
        (["env.normalizer=gpu"], "env.normalizer must be 'policy' or 'env'; got 'gpu'."),
        (["collector.compile_policy=yes"], "collector.compile_policy must be true or false; got 'yes'."),
        (["env.bookkeeping=1"], "env.bookkeeping must be true or false; got 1."),
        (["env.normalizer=policy", "collector.workers=3"], "collector.frames_per_batch=2048 must be a multiple of"),
        (
            ["env.normalizer=policy", "collector.workers=2", "env.num_envs=2"],
            "runs one env per worker; got env.num_envs=2",
        ),
    ],
)
def test_bad_collection_settings(tmp_path, overrides, message):
    from .conftest import script_error

    assert message in script_error("train_ppo.py", *overrides, f"hydra.run.dir={tmp_path}")


def test_resuming_a_vecnorm_run_with_the_policy_normalizer_is_refused(tmp_path, script_runner):
    from .conftest import script_error

    script_runner("train_ppo.py", *PPO_SINGLE, "collector.total_frames=128", f"hydra.run.dir={tmp_path}")
    stderr = script_error(
        "train_ppo.py",
        *PPO_TINY,
        "env.normalizer=policy",
        "collector.total_frames=256",
        f"checkpoint.resume={tmp_path}/ppo.pt",
    )
    assert "was trained with env.normalizer=env" in stderr
