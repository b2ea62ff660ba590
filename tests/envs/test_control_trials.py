import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from torchrl_multicalf.controllers import TreasureCollectingRobotController
from torchrl_multicalf.envs import ROBOT_ID, ControlTrialsEnv
from torchrl_multicalf.envs.treasure_collecting_robot import TreasureCollectingRobotEnv
from torchrl_multicalf.evaluation import run_trials


class TestControlTrialsEnv:
    def test_specs(self):
        check_env_specs(ControlTrialsEnv(ROBOT_ID, seeds=[20260801, 20260802]))

    def test_is_run_trials_with_early_ends(self):
        # the robot's trials end at 103 and 90 steps: through TorchRL's rollout (and its automatic reset of the trial
        # done) the float32 sums of the rewards are run_trials' returns bit for bit, and the lengths its lengths
        seeds = [20260801, 20260802]
        env = ControlTrialsEnv(ROBOT_ID, seeds=seeds, horizon=120)
        rollout = env.rollout(120, TreasureCollectingRobotController(), break_when_any_done=False)
        returns = torch.zeros(2)
        for t in range(120):
            returns = returns + rollout["next", "reward"][:, t, 0]
        ref = run_trials(
            ROBOT_ID, TreasureCollectingRobotController(), seeds, in_goal=TreasureCollectingRobotEnv.in_goal
        )
        assert np.array_equal(returns.numpy(), ref.returns) and env.lengths.tolist() == ref.lengths.tolist() == [
            103,
            90,
        ]
        assert rollout["next", "done"][1, 89:, 0].all() and not rollout["done"][1, 90:, 0].any()  # reset, done again
        assert np.array_equal(rollout["next", "observation"][:, -1].numpy(), ref.final_observation)

    def test_reset_restarts_every_trial(self):
        env = ControlTrialsEnv(ROBOT_ID, seeds=[5], horizon=3)
        first = env.reset()["observation"]
        env.rollout(3, TreasureCollectingRobotController())
        assert torch.equal(env.reset()["observation"], first) and env.lengths.tolist() == [0]

    def test_reset_of_a_running_trial_refused(self):
        env = ControlTrialsEnv(ROBOT_ID, seeds=[1, 2])
        env.reset()
        with pytest.raises(RuntimeError, match="a '_reset' mask may name only trials that ended"):
            env.reset(TensorDict(_reset=torch.tensor([[True], [False]]), batch_size=[2]))

    def test_not_an_id(self):
        with pytest.raises(TypeError, match="env_id must be a registered Gymnasium id .* got int"):
            ControlTrialsEnv(3, seeds=[1])  # type: ignore[arg-type]
