import numpy as np
import pytest
import torch

from torchrl_multicalf.controllers import ContaminatedZoneAUVController, TreasureCollectingRobotController
from torchrl_multicalf.envs import AUV_ID, CARTPOLE_SWING_UP_ID, ROBOT_ID
from torchrl_multicalf.envs.contaminated_zone_auv import ContaminatedZoneAUVEnv
from torchrl_multicalf.envs.treasure_collecting_robot import TreasureCollectingRobotEnv
from torchrl_multicalf.evaluation import TrialOutcome, run_trials
from torchrl_multicalf.testing import ConstantActor


class TestRunTrials:
    def test_masks_after_the_end(self):
        # the robot's trials end at different steps: each return stops there (the published 103 and 90)
        out = run_trials(
            ROBOT_ID,
            TreasureCollectingRobotController(),
            [20260801, 20260802],
            in_goal=TreasureCollectingRobotEnv.in_goal,
        )
        assert isinstance(out, TrialOutcome)
        assert out.lengths.tolist() == [103, 90] and out.goal.tolist() == [True, True]
        assert out.mean_return == float(out.returns.mean(dtype=np.float64)) and out.goal_rate == 1.0

    def test_goal_not_reached(self):
        # turning in place never reaches the goal: 1000 steps, truncated, outside the goal set
        out = run_trials(ROBOT_ID, ConstantActor([3.0]), [1], in_goal=TreasureCollectingRobotEnv.in_goal)
        assert out.lengths.tolist() == [1000] and out.goal.tolist() == [False]

    def test_horizon_cuts_off(self):
        out = run_trials(
            AUV_ID, ContaminatedZoneAUVController(), [20260801], in_goal=ContaminatedZoneAUVEnv.in_goal, horizon=10
        )
        assert out.lengths.tolist() == [10] and out.goal.tolist() == [False]

    def test_half_width(self):
        out = TrialOutcome(np.arange(4), np.array([1.0, 2.0, 3.0, 4.0], dtype=np.float32), np.ones(4), np.ones(4, bool))
        assert out.ci95 == pytest.approx(1.96 * np.std([1.0, 2.0, 3.0, 4.0]) / 2)

    def test_no_seeds(self):
        with pytest.raises(ValueError, match="seeds must hold at least one trial's seed"):
            run_trials(ROBOT_ID, ConstantActor([0.0]), [], in_goal=TreasureCollectingRobotEnv.in_goal)

    def test_goal_box_and_a_callable_policy(self):
        # a policy that does nothing: hanging cart-poles never reach the goal box; the final observation is kept
        box = ((0.0, 0.0, 1.0, 0.0, 0.0), (0.3, 0.3, 0.05, 0.05, 0.05))
        out = run_trials(CARTPOLE_SWING_UP_ID, lambda obs: torch.zeros(obs.shape[0], 1), [1, 2], in_goal=box)
        assert out.goal.tolist() == [False, False] and out.lengths.tolist() == [1000, 1000]
        assert out.final_observation.shape == (2, 5) and out.final_observation.dtype == np.float32

    def test_not_a_policy(self):
        with pytest.raises(TypeError, match="policy must be a TensorDictModuleBase .* got int"):
            run_trials(ROBOT_ID, 3, [1], in_goal=TreasureCollectingRobotEnv.in_goal)  # type: ignore[arg-type]

    def test_not_a_goal_test(self):
        with pytest.raises(TypeError, match="in_goal must be a callable .* got int"):
            run_trials(ROBOT_ID, ConstantActor([0.0]), [1], in_goal=3)  # type: ignore[arg-type]
