import numpy as np
import pytest
import torch
from tensordict import TensorDict

from tests.envs.published_trials import published_rows, run_published
from torchrl_multicalf.controllers import ContaminatedZoneAUVController
from torchrl_multicalf.envs import AUV_ID
from torchrl_multicalf.envs.contaminated_zone_auv import ContaminatedZoneAUVEnv


class TestContaminatedZoneAUVController:
    def test_published_trials_bit_for_bit(self):
        # all 100 published fallback trials (seed 20260801 + i), the published accounting, goal on every trial
        rows = published_rows("auv_fallback_trials.txt")
        seeds = [int(s) for s, _ in rows]
        assert seeds == list(range(20260801, 20260901))
        returns, lengths, goal = run_published(
            AUV_ID, ContaminatedZoneAUVController(), seeds, ContaminatedZoneAUVEnv.in_goal
        )
        assert np.array_equal(returns, np.array([float(r) for _, r in rows], dtype=np.float32))
        assert float(returns.mean(dtype=np.float64)) == -660.16982421875  # main_results.csv
        assert float(1.96 * returns.astype(np.float64).std() / 10) == pytest.approx(15.572232035749414, rel=1e-12)
        assert lengths.tolist() == [1500] * 100 and goal.all()

    def test_older_gains_miss_the_published_mean(self):
        # AUV_ROBOT.md: kp_y 2.0 without the margin is an older fallback (-575.2), not the published one
        seeds = list(range(20260801, 20260811))
        rows = published_rows("auv_fallback_trials.txt")[:10]
        returns, _, _ = run_published(
            AUV_ID, ContaminatedZoneAUVController(kp_y=2.0, margin=0.0), seeds, ContaminatedZoneAUVEnv.in_goal
        )
        assert not np.array_equal(returns, np.array([float(r) for _, r in rows], dtype=np.float32))

    def test_hand_computed_thrusts(self):
        # pointing up (cos 0, sin 1) under the hole at rest: F_y = 0.5 + 0.6 * (4.1 - 4) = 0.56 -> all longitudinal
        obs = torch.tensor([[0.0, 4.0, 0.0, 1.0, 0.0, 0.0, 0.0], [0.2, 1.0, 1.0, 0.0, 0.1, 0.0, 0.0]])
        out = ContaminatedZoneAUVController()(TensorDict(observation=obs, batch_size=[2]))["action"]
        # second row: pointing right (cos 1): F_long = F_x = -0.3 - 0.08, F_lat = F_y = 0.5 + 0.6 * 3.1 -> clipped 0.5
        f32 = np.float32
        lift = f32(0.5) + f32(0.6) * (f32(4.1) - f32(4.0))  # float32, as the controller computes it
        push = -f32(1.5) * f32(0.2) - f32(0.8) * f32(0.1)
        assert out.tolist() == [[float(lift), 0.0], [float(push), 0.5]]
        assert (round(float(lift), 6), round(float(push), 6)) == (0.56, -0.38)

    def test_float32_arithmetic(self):
        obs = torch.rand(3, 7, dtype=torch.float64)
        assert ContaminatedZoneAUVController().thrust(obs).dtype == torch.float64
        assert ContaminatedZoneAUVController().thrust(obs.float()).dtype == torch.float32

    def test_wrong_observation(self):
        with pytest.raises(ValueError, match=r"last dim 7\); got shape \(2, 5\)"):
            ContaminatedZoneAUVController().thrust(torch.zeros(2, 5))

    def test_bad_clip(self):
        with pytest.raises(ValueError, match="max_lat must be positive; got 0.0"):
            ContaminatedZoneAUVController(max_lat=0.0)
