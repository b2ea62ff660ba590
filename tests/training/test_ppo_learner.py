"""PPOLearner: epochs and minibatches, the annealed learning rate, the observation statistics, its checkpoint part."""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict.nn import TensorDictSequential
from torchrl.envs import VecNorm

from torchrl_multicalf.agents.checkpoint import SHIPPED_DIR, CheckpointError
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.training.ppo_learner import PPOLearner, frozen_norm, vecnorm_of


def config(*overrides):
    with initialize_config_dir(str(SHIPPED_DIR.parent / "conf"), version_base="1.3"):
        return compose(
            "ppo",
            [
                "env.name=Pendulum-v1",
                "network.hidden_sizes=[8]",
                "env.num_envs=1",
                "collector.frames_per_batch=8",
                "collector.total_frames=32",
                "loss.mini_batch_size=4",
                "loss.ppo_epochs=2",
                "optim.compile_update=false",
                *overrides,
            ],
        )


def learner_and_batch(*overrides):
    torch.manual_seed(0)
    env = make_gym_env("Pendulum-v1", num_envs=1, seed=0)
    learner = PPOLearner.from_config(config(*overrides), env)
    with torch.no_grad():
        batch = env.rollout(8, learner.collect_policy).reshape(-1)
    return learner, batch


class TestPPOLearner:
    def test_epochs_of_minibatches_and_the_annealed_rate(self):
        learner, batch = learner_and_batch()
        metrics = learner.learn(batch, frames=8)
        # 2 epochs x 2 minibatches; 32 frames = 4 batches = 16 steps; the 4th step ran at lr * (1 - 3/16)
        assert learner.updates == 4 and learner.total_updates == 16
        assert metrics["train/lr"] == pytest.approx(3e-4 * 13 / 16, rel=1e-12)
        assert sorted(metrics) == ["train/loss_critic", "train/loss_entropy", "train/loss_objective", "train/lr"]

    def test_the_running_statistics_take_the_batch_after_the_steps(self):
        learner, batch = learner_and_batch()
        assert learner.normalizer.loc.tolist() == [0.0, 0.0, 0.0]
        learner.learn(batch, frames=8)
        assert not torch.equal(learner.normalizer.loc, torch.zeros(3))
        frozen = learner.checkpoint_fields()["obs_norm"]
        assert torch.equal(frozen["loc"], learner.normalizer.loc) and frozen["clip"] == 10.0

    def test_without_normalisation_the_actor_is_evaluated(self):
        learner, _ = learner_and_batch("env.normalize_observation=false")
        assert learner.normalizer is None and learner.vecnorm is None
        assert learner.eval_policy() is learner.actor and learner.checkpoint_fields()["obs_norm"] is None

    def test_vecnorm_statistics_are_frozen_for_evaluation(self):
        env = make_gym_env("Pendulum-v1", num_envs=1, seed=0, extra_transforms=[VecNorm(in_keys=["observation"])])
        learner = PPOLearner.from_config(config("env.normalizer=env"), env)
        assert learner.normalizer is None and learner.vecnorm is vecnorm_of(env)
        with torch.no_grad():
            env.rollout(8, learner.collect_policy)
        policy = learner.eval_policy()
        assert isinstance(policy, TensorDictSequential) and policy[1] is learner.actor
        assert torch.equal(policy[0].loc, learner.vecnorm.loc["observation"])
        assert torch.equal(learner.checkpoint_fields()["obs_norm"]["scale"], learner.vecnorm.scale["observation"])

    def test_resume_restores_weights_statistics_and_optimiser(self):
        learner, batch = learner_and_batch()
        learner.learn(batch, frames=8)
        ts = {**learner.train_state(full=True), "updates": learner.updates}
        weights = learner.checkpoint_fields()["weights"]
        env = make_gym_env("Pendulum-v1", num_envs=1, seed=0)
        again = PPOLearner.from_config(config(), env, train_state=ts, weights=weights)
        assert again.updates == 4 and torch.equal(again.normalizer.loc, learner.normalizer.loc)
        for a, b in zip(learner.actor.parameters(), again.actor.parameters(), strict=True):
            assert torch.equal(a, b)
        assert again.update.optimizer.state_dict()["state"][0]["step"] == 4

    def test_resume_of_a_vecnorm_run_with_the_policy_normaliser_is_refused(self):
        learner, _ = learner_and_batch()
        ts = {**learner.train_state(full=True), "normalizer": None, "updates": 0}
        env = make_gym_env("Pendulum-v1", num_envs=1, seed=0)
        with pytest.raises(CheckpointError, match="was trained with env.normalizer=env"):
            PPOLearner.from_config(config(), env, train_state=ts, weights=learner.checkpoint_fields()["weights"])


def test_frozen_norm_of_nothing_is_none():
    assert frozen_norm(None, clip=5.0) is None
    assert vecnorm_of(make_gym_env("Pendulum-v1", num_envs=1, seed=0)) is None
