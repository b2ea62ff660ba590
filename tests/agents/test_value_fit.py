import pytest
import torch
from tensordict import TensorDict

from torchrl_multicalf.agents import load_value
from torchrl_multicalf.agents.value_fit import discounted_returns, fit_value
from torchrl_multicalf.controllers import TreasureCollectingRobotController, make_controller
from torchrl_multicalf.envs import ROBOT_ID, make_gym_env
from torchrl_multicalf.testing import ConstantActor, MockEnv


class TestDiscountedReturns:
    def test_by_hand(self):
        reward = torch.tensor([[[1.0], [2.0], [3.0], [4.0], [5.0]]])
        done = torch.tensor([[[False], [False], [True], [False], [True]]])
        g, ended = discounted_returns(reward, done, 0.9)
        # 1 + 0.9 * 2 + 0.81 * 3, 2 + 0.9 * 3, 3 | 4 + 0.9 * 5, 5
        assert g.flatten().tolist() == pytest.approx([5.23, 4.7, 3.0, 8.5, 5.0])
        assert ended.all()

    def test_cut_off_episode_is_masked(self):
        _, ended = discounted_returns(torch.ones(2, 3, 1), torch.zeros(2, 3, 1, dtype=torch.bool), 0.99)
        assert not ended.any()


class TestFitValue:
    def test_a_terminating_task(self):
        # the robot's fallback ends its episodes at the goal (89-120 steps): every step's return stops there
        torch.manual_seed(0)
        env = make_gym_env(ROBOT_ID, num_envs=16, seed=0, max_episode_steps=1000)
        fitted = fit_value(
            env, TreasureCollectingRobotController(), gamma=0.99, max_episode_steps=300, rounds=1, epochs=20
        )
        assert fitted.stats["gamma"] == 0.99 and 16 * 80 < fitted.stats["samples"] < 16 * 300
        assert fitted.stats["validation_r2"] > 0.0  # better than the mean on held-out states (16 episodes, 20 epochs)
        out = fitted.value(TensorDict(observation=torch.zeros(3, 9), batch_size=[3]))
        assert out["state_value"].shape == (3, 1)

    def test_mock_returns_are_exact_targets(self):
        # MockEnv: reward = the action (0.5) every step, episodes of 4 steps: G_t = 0.5 * (1 + g + ...), a fit of
        # a constant-in-t target is easy to check against
        torch.manual_seed(0)
        fitted = fit_value(MockEnv([4] * 8), ConstantActor([0.5]), gamma=1.0, max_episode_steps=8, epochs=200, lr=1e-2)
        assert fitted.stats["return_mean"] == pytest.approx(0.5 * (4 + 3 + 2 + 1) / 4)

    def test_bad_gamma(self):
        with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\] \(the base critic's discount"):
            fit_value(MockEnv([3]), ConstantActor([0.5]), gamma=0.0, max_episode_steps=3)

    def test_episodes_longer_than_the_rollout(self):
        with pytest.raises(ValueError, match="only 0 states of episodes that ended within max_episode_steps=3"):
            fit_value(MockEnv([10]), ConstantActor([0.5]), gamma=0.9, max_episode_steps=3)


def test_fit_value_script_any_controller(tmp_path):
    from tests.scripts.conftest import run_script

    run_script(
        "fit_value.py",
        f"env.name={ROBOT_ID}",
        "env.controller=treasure_collecting_robot",
        "env.num_envs=8",
        "env.rounds=1",
        "env.max_episode_steps=300",
        "optim.epochs=5",
        f"checkpoint.path={tmp_path / 'robot_value.pt'}",
        f"hydra.run.dir={tmp_path / 'run'}",
    )
    value = load_value(tmp_path / "robot_value.pt")
    assert value(TensorDict(observation=torch.zeros(1, 9), batch_size=[1]))["state_value"].shape == (1, 1)
    assert make_controller("treasure_collecting_robot").max_turn == pytest.approx(3.141592653589793)
