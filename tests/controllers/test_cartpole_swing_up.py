"""The cart-pole swing-up controller: energy, the energy law, the PD catch, the blend, the brake, offset and clip."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict

from torchrl_multicalf.controllers import CartPoleSwingUpController


def force(obs, **kwargs):
    ctrl = CartPoleSwingUpController(**kwargs)
    return ctrl(TensorDict(observation=torch.tensor(obs), batch_size=[len(obs)]))["action"].flatten().tolist()


class TestCartPoleSwingUpController:
    def test_energy(self):
        # J = 4/3 * 0.1 * 0.25 = 1/30, m l g = 0.49
        obs = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0], [0.0, 0.0, -1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 0.0, 3.0]])
        assert CartPoleSwingUpController().energy(obs).flatten().tolist() == pytest.approx([0.0, -0.98, 0.15])

    def test_energy_law_away_from_upright(self):
        # hanging (cos -1, w = 0), x 0.5, theta_dot 1: E = 1/60 - 0.98, a* = 2.2 (E (-1)(1)) - 0.5,
        # u_E = 1.1 a* + (-1) 0.05 (0 - a*) * 30
        energy = 1 / 60 - 0.98
        accel = 2.2 * (-energy) - 0.5
        expected = 1.1 * accel + 1.5 * accel + 2.3
        assert force([[0.5, 0.0, -1.0, 0.0, 1.0]]) == pytest.approx([expected], rel=1e-6)

    def test_energy_law_cart_terms(self):
        # theta = -pi/2 (cos 0, sin -1), x_dot 1, x 0.2, theta_dot 2: E = 2/30 - 0.49 (times cos 0 = 0),
        # a* = 2.2 (0 - 0.6) - (0.2 + 4.1) = -5.62; u_E = 1.1 a* + 0.05 * 4 (the m l sin theta_dot^2 term)
        expected = 1.1 * (-5.62) + 0.2 + 2.3
        assert force([[0.2, 1.0, 0.0, -1.0, 2.0]]) == pytest.approx([expected], rel=1e-6)

    def test_pd_catch_upright(self):
        # cos 1: w = 1, u = 8.4735 x + 21.756 theta_dot + 11.739 x_dot (theta 0), plus 2.3
        expected = 8.4735 * 0.1 + 21.756 * 0.05 - 11.739 * 0.2 + 2.3
        assert force([[0.1, -0.2, 1.0, 0.0, 0.05]]) == pytest.approx([expected], rel=1e-6)

    def test_pd_uses_the_angle(self):
        theta = 0.05  # cos 0.99875 > 0.87: pure PD
        expected = 81.648 * theta - 21.756 * 0.1 + 2.3
        assert force([[0.0, 0.0, math.cos(theta), math.sin(theta), -0.1]]) == pytest.approx([expected], rel=1e-6)

    @pytest.mark.parametrize(("cos", "weight"), [(0.82, 0.5), (0.795, 0.15625), (0.77, 0.0), (0.87, 1.0)])
    def test_smoothstep_blend(self, cos, weight):
        # s = (cos - 0.77) / 0.1; w = s^2 (3 - 2 s): 0.5 -> 0.5, 0.25 -> 0.15625 (no offset, no clip)
        obs = [[0.3, 0.4, cos, math.sqrt(1 - cos**2), 0.5]]
        raw = {"offset": 0.0, "max_force": 1e6}
        energy_only = force(obs, blend=(0.9, 0.95), **raw)[0]
        pd_only = force(obs, blend=(0.1, 0.2), **raw)[0]
        assert force(obs, **raw) == pytest.approx([(1 - weight) * energy_only + weight * pd_only], rel=1e-5)  # float32
        assert abs(energy_only - pd_only) > 1.0  # a wrong weight would show

    def test_brake(self):
        obs = [
            [1.0, 5.0, 1.0, 0.0, 0.0],  # out to the right, fast to the right: -10, plus the offset
            [-1.0, -5.0, 1.0, 0.0, 0.0],  # +10 + 2.3 is clipped to 10
            [-1.0, 5.0, 1.0, 0.0, 0.0],  # on the left moving right: the brake follows x_dot, not x
        ]
        assert force(obs) == pytest.approx([-7.7, 10.0, -7.7])

    def test_no_brake_inside_the_thresholds(self):
        slow, central = [[1.0, 4.4, 1.0, 0.0, 0.0]], [[0.7, 5.0, 1.0, 0.0, 0.0]]
        assert force(slow) == pytest.approx([min(8.4735 + 11.739 * 4.4 + 2.3, 10.0)])
        assert force(central) == pytest.approx([min(8.4735 * 0.7 + 11.739 * 5.0 + 2.3, 10.0)])
        assert force([[0.7, -0.5, 1.0, 0.0, 0.0]]) == pytest.approx([8.4735 * 0.7 - 11.739 * 0.5 + 2.3], rel=1e-6)

    def test_offset_then_clip(self):
        assert force([[0.0, 0.0, 1.0, 0.0, 0.0]]) == pytest.approx([2.3])
        assert force([[0.0, 0.0, 1.0, 0.0, 10.0], [0.0, 0.0, 1.0, 0.0, -10.0]]) == pytest.approx([10.0, -10.0])
        assert force([[0.0, 0.0, 1.0, 0.0, 0.0]], offset=0.0) == [0.0]

    def test_batch_shapes_and_dtype(self):
        ctrl = CartPoleSwingUpController()
        obs = torch.randn(2, 3, 5, generator=torch.Generator().manual_seed(0))
        out = ctrl(TensorDict(observation=obs, batch_size=[2, 3]))["action"]
        assert out.shape == (2, 3, 1) and out.dtype == torch.float32
        assert torch.equal(out[1, 2], ctrl.force(obs[1, 2]))

    def test_keys(self):
        ctrl = CartPoleSwingUpController(observation_key=("agent", "obs"), action_key="force")
        td = ctrl(TensorDict({("agent", "obs"): torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0]])}, batch_size=[1]))
        assert td["force"].flatten().tolist() == pytest.approx([2.3])

    @pytest.mark.parametrize(
        ("kwargs", "match"),
        [
            ({"max_force": 0.0}, "max_force must be positive; got 0.0"),
            ({"pole_mass": -1.0}, "pole_mass must be positive; got -1.0"),
            ({"pd_gains": (1.0, 2.0)}, r"pd_gains must be four gains \(theta, x, theta_dot, x_dot\); got 2"),
            ({"blend": (0.9, 0.8)}, r"blend must be an interval \(c0, c1\) of cos\(theta\) with c0 < c1"),
        ],
    )
    def test_invalid(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            CartPoleSwingUpController(**kwargs)
