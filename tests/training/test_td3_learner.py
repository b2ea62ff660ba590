"""TD3Learner: the replay buffer and its checkpoint part, the update schedule, the guard's metrics."""

from __future__ import annotations

import pytest
import torch
from hydra import compose, initialize_config_dir
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_multicalf.agents.checkpoint import SHIPPED_DIR, CheckpointError
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.training.td3_learner import TD3Learner, guard_metrics, replay_state, restore_replay


def config(*overrides):
    with initialize_config_dir(str(SHIPPED_DIR.parent / "conf"), version_base="1.3"):
        return compose(
            "td3",
            [
                "env.name=Pendulum-v1",
                "network.hidden_sizes=[8]",
                "optim.compile_update=false",
                "optim.buffer_size=64",
                "optim.batch_size=4",
                "collector.frames_per_batch=4",
                "collector.init_random_frames=8",
                "optim.utd_ratio=1.0",
                *overrides,
            ],
        )


@pytest.fixture
def learner_and_batch():
    torch.manual_seed(0)
    env = make_gym_env("Pendulum-v1", num_envs=1, seed=0)
    learner = TD3Learner.from_config(config(), env)
    with torch.no_grad():
        batch = env.rollout(4, learner.explore).reshape(-1)
    return learner, batch


class TestTD3Learner:
    def test_no_update_before_the_warm_up_frames(self, learner_and_batch):
        learner, batch = learner_and_batch
        assert learner.learn(batch, frames=4) == {}
        assert (learner.updates, len(learner.replay_buffer)) == (0, 4)

    def test_updates_per_batch_with_delayed_actor_steps(self, learner_and_batch):
        learner, batch = learner_and_batch
        actor_before = [p.clone() for p in learner.actor.parameters()]
        metrics = learner.learn(batch, frames=8)
        assert learner.updates == 4 and sorted(metrics) == ["train/a_loss", "train/q_loss"]
        assert all(not torch.equal(a, b) for a, b in zip(actor_before, learner.actor.parameters(), strict=True))

    def test_train_state_keeps_the_buffer_only_when_asked_and_full(self, learner_and_batch):
        learner, batch = learner_and_batch
        learner.learn(batch, frames=4)
        assert learner.save_buffer  # conf/td3.yaml's checkpoint.save_buffer
        learner.save_buffer = False
        assert learner.train_state(full=True)["replay"] is None
        learner.save_buffer = True
        assert learner.train_state(full=False)["replay"] is None
        assert learner.train_state(full=True)["replay"]["len"] == 4

    def test_resume_restores_loss_optimisers_and_buffer(self, learner_and_batch):
        learner, batch = learner_and_batch
        learner.save_buffer = True
        learner.learn(batch, frames=8)
        ts = {**learner.train_state(full=True), "updates": learner.updates}
        env = make_gym_env("Pendulum-v1", num_envs=1, seed=0)
        again = TD3Learner.from_config(config(), env, train_state=ts, bookkeeping=True)
        assert again.updates == 4 and len(again.replay_buffer) == 4
        for a, b in zip(learner.loss.parameters(), again.loss.parameters(), strict=True):
            assert torch.equal(a, b)
        assert again.update.critic_optimizer.state_dict()["state"][0]["step"] == 4

    def test_checkpoint_weights_are_copies(self, learner_and_batch):
        learner, _ = learner_and_batch
        fields = learner.checkpoint_fields()
        assert fields["obs_dim"] == 3 and fields["action_high"].tolist() == [2.0]
        q = fields["weights"]["qvalue"]
        first = next(iter(q))
        q[first].add_(1.0)
        assert not torch.equal(q[first], learner.loss.qvalue_network_params.flatten_keys(".")[first])

    def test_bad_compile_update(self):
        env = make_gym_env("Pendulum-v1", num_envs=1, seed=0)
        with pytest.raises(ValueError, match="optim.compile_update must be true, false, critic or dynamo; got 'yes'"):
            TD3Learner.from_config(config("optim.compile_update=yes"), env)


class TestReplayState:
    def buffer(self, size=100):
        return TensorDictReplayBuffer(storage=LazyTensorStorage(size), batch_size=2)

    def test_round_trip_keeps_rows_and_cursor(self):
        rb = self.buffer(4)
        rb.extend(TensorDict({"x": torch.arange(6.0)}, batch_size=[6]))  # wraps around: cursor at 2
        again = self.buffer(4)
        restore_replay(again, replay_state(rb), bookkeeping=False, path="td3.pt")
        assert again[:]["x"].tolist() == [4.0, 5.0, 2.0, 3.0]
        again.extend(TensorDict({"x": torch.tensor([9.0])}, batch_size=[1]))
        rb.extend(TensorDict({"x": torch.tensor([9.0])}, batch_size=[1]))
        assert again[:]["x"].tolist() == rb[:]["x"].tolist() == [4.0, 5.0, 9.0, 3.0]

    def test_only_the_filled_rows_are_saved(self):
        rb = self.buffer(1000)
        rb.extend(TensorDict({"x": torch.arange(3.0)}, batch_size=[3]))
        assert replay_state(rb)["data"]["x"].untyped_storage().nbytes() == 12

    def test_a_lean_buffer_on_a_bookkeeping_env_is_refused(self):
        rb = self.buffer()
        rb.extend(TensorDict({"x": torch.arange(3.0)}, batch_size=[3]))
        with pytest.raises(CheckpointError, match="'td3.pt' holds a replay buffer collected with env.bookkeeping"):
            restore_replay(self.buffer(), replay_state(rb), bookkeeping=True, path="td3.pt")


class TestGuardMetrics:
    def test_base_actions_when_guarded(self):
        class Relax:
            def total(self):
                return 80.0

        batch = TensorDict(
            {
                "next": {
                    "done": torch.tensor([[True], [True]]),
                    "goal_distance": torch.tensor([[0.0], [0.5]]),
                    "episode_max_goal_distance": torch.tensor([[1.0], [2.0]]),
                    "multicalf": {"base_count": torch.tensor([[3], [5]])},
                }
            },
            batch_size=[2],
        )
        assert guard_metrics(batch, Relax()) == {
            "train/goal_at_end": 0.5,
            "train/worst_distance": 1.5,
            "train/worst_distance_max": 2.0,
            "train/base_actions": 4.0,
            "train/base_actions_max": 5.0,
            "train/relax_total": 80.0,
        }

    def test_nothing_without_a_finished_episode(self):
        batch = TensorDict({"next": {"done": torch.tensor([[False]])}}, batch_size=[1])
        assert guard_metrics(batch) == {}
