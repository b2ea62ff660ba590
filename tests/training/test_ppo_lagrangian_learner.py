"""PPOLagrangianLearner: the multiplier stepped once per batch, the cost head trained, both in its checkpoint."""

from __future__ import annotations

import math

import pytest
import torch
from hydra import compose, initialize_config_dir

from torchrl_multicalf.agents import load_ppo
from torchrl_multicalf.agents.checkpoint import SHIPPED_DIR, CheckpointError
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.objectives import PPOLagrangianLoss
from torchrl_multicalf.training.ppo_lagrangian_learner import PPOLagrangianLearner
from torchrl_multicalf.training.ppo_learner import PPOLearner


def config(*overrides, name="ppo_lagrangian_pendulum"):
    with initialize_config_dir(str(SHIPPED_DIR.parent / "conf"), version_base="1.3"):
        return compose(
            name,
            [
                "network.hidden_sizes=[8]",
                "collector.frames_per_batch=200",
                "collector.total_frames=400",
                "loss.mini_batch_size=100",
                "loss.ppo_epochs=2",
                *overrides,
            ],
        )


def learner_and_batch(*overrides, steps=200):
    torch.manual_seed(0)
    cfg = config(*overrides)
    env = make_gym_env("Pendulum-v1", num_envs=1, seed=0, extra_transforms=PPOLagrangianLearner.env_transforms(cfg))
    learner = PPOLagrangianLearner.from_config(cfg, env)
    with torch.no_grad():
        batch = env.rollout(steps, learner.collect_policy, break_when_any_done=False).reshape(-1)
    return learner, batch


class TestPPOLagrangianLearner:
    def test_the_env_it_needs(self):
        learner, batch = learner_and_batch()
        # t / T appended, the terminal cost 1 where the hanging pendulum's episode ends, 0 elsewhere
        assert batch["observation"].shape == (200, 4)
        assert torch.equal(batch["observation"][:3, -1], torch.tensor([0.0, 1.0, 2.0]) / 200)
        assert batch["next", "cost"].flatten().tolist() == [0.0] * 199 + [1.0]
        assert isinstance(learner.loss, PPOLagrangianLoss) and learner.horizon == 200

    def test_the_multiplier_steps_once_per_batch_before_its_epochs(self):
        learner, batch = learner_and_batch()
        metrics = learner.learn(batch, frames=200)
        # one episode ended, outside the goal: lambda = 0 + 0.1 * (1 - 0.05), once for the batch's 2 x 2 steps
        assert metrics["train/episode_cost"] == 1.0 and metrics["train/lagrange_multiplier"] == pytest.approx(0.095)
        assert learner.updates == 4 and learner.multiplier() == pytest.approx(0.095)
        assert "train/loss_cost_critic" in metrics and math.isfinite(metrics["train/loss_cost_critic"])

    def test_a_batch_where_no_episode_ends_leaves_the_multiplier(self):
        learner, batch = learner_and_batch(steps=100)
        metrics = learner.learn(batch, frames=100)
        assert math.isnan(metrics["train/episode_cost"]) and metrics["train/lagrange_multiplier"] == 0.0

    def test_the_cost_head_learns(self):
        learner, batch = learner_and_batch()
        before = {k: v.clone() for k, v in learner.loss.cost_critic_network.state_dict().items()}
        learner.learn(batch, frames=200)
        after = learner.loss.cost_critic_network.state_dict()
        assert any(not torch.equal(before[k], after[k]) for k in before)

    def test_checkpoint_and_resume(self, tmp_path):
        learner, batch = learner_and_batch()
        learner.learn(batch, frames=200)
        fields = learner.checkpoint_fields()
        assert fields["weights"]["constraint"] == {
            "multiplier": pytest.approx(0.095),
            "epsilon": 0.05,
            "time_horizon": 200,
        }
        ts = {**learner.train_state(full=True), "updates": learner.updates}
        cfg = config()
        env = make_gym_env("Pendulum-v1", num_envs=1, seed=0, extra_transforms=PPOLagrangianLearner.env_transforms(cfg))
        resumed = PPOLagrangianLearner.from_config(cfg, env, train_state=ts, weights=fields["weights"])
        assert resumed.multiplier() == learner.multiplier() and resumed.updates == 4
        for key, value in learner.loss.cost_critic_network.state_dict().items():
            assert torch.equal(resumed.loss.cost_critic_network.state_dict()[key], value)

    def test_resuming_an_unconstrained_run_is_refused(self):
        plain, _ = learner_and_batch()
        weights = plain.checkpoint_fields()["weights"]
        del weights["cost_value"]
        cfg = config()
        env = make_gym_env("Pendulum-v1", num_envs=1, seed=0, extra_transforms=PPOLagrangianLearner.env_transforms(cfg))
        with pytest.raises(CheckpointError, match="holds no cost value head or multiplier"):
            PPOLagrangianLearner.from_config(cfg, env, train_state={"optim": None}, weights=weights)

    def test_needs_the_constraint_block(self):
        cfg = config("constraint.enabled=false")
        with pytest.raises(ValueError, match="PPOLagrangianLearner needs constraint.enabled=true"):
            PPOLagrangianLearner.from_config(cfg, make_gym_env("Pendulum-v1", num_envs=1, seed=0))

    def test_is_a_ppo_learner_whose_checkpoint_load_ppo_reads(self, tmp_path):
        from torchrl_multicalf.agents.checkpoint import checkpoint_payload, save_checkpoint

        learner, _ = learner_and_batch()
        assert isinstance(learner, PPOLearner) and learner.algo == "ppo"
        path = save_checkpoint(
            tmp_path / "lag.pt",
            checkpoint_payload(
                algo="ppo", env_id="Pendulum-v1", frames=0, config={}, train_state={}, **learner.checkpoint_fields()
            ),
        )
        actor, _ = load_ppo(path)
        obs = torch.zeros(2, 4)
        from tensordict import TensorDict
        from torchrl.envs.utils import ExplorationType, set_exploration_type

        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            mine = learner.actor(TensorDict(observation=obs, batch_size=[2]))["action"]
            loaded = actor(TensorDict(observation=obs, batch_size=[2]))["action"]
        assert torch.equal(mine, loaded)
