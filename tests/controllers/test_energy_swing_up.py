"""The Pendulum energy controller reaches the goal box from Pendulum-v1's start distribution."""

from __future__ import annotations

import math

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import Compose, DoubleToFloat, GymEnv, SerialEnv, TransformedEnv

from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs.goal_distance import BoxGoalDistance

GOAL = ([1.0, 0.0, 0.0], [0.05, 0.05, 0.3])


class TestEnergySwingUpController:
    def test_energy(self):
        ctrl = EnergySwingUpController()
        obs = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0], [1.0, 0.0, 2.0]])
        assert ctrl.energy(obs).flatten().tolist() == [0.0, -30.0, 2.0]

    def test_pumps_towards_zero_energy(self):
        ctrl = EnergySwingUpController()
        obs = torch.tensor([[-1.0, 0.0, 1.0], [-1.0, 0.0, -1.0], [0.0, 1.0, 9.0]])  # E<0, E<0, E>0
        torque = ctrl(TensorDict(observation=obs, batch_size=[3]))["action"].flatten().tolist()
        assert torque == pytest.approx([0.6, -0.6, -0.6])

    def test_kick_at_rest(self):
        ctrl = EnergySwingUpController()
        out = ctrl(TensorDict(observation=torch.tensor([[-1.0, 0.0, 0.0]]), batch_size=[1]))
        assert out["action"].item() == pytest.approx(0.6)

    def test_pd_catch_and_clip(self):
        ctrl = EnergySwingUpController()
        obs = torch.tensor([[math.cos(0.2), math.sin(0.2), -0.1], [math.cos(0.3), math.sin(0.3), -0.1]])
        u = ctrl(TensorDict(observation=obs, batch_size=[2]))["action"].flatten().tolist()
        assert u == pytest.approx([-12 * math.sin(0.2) + 0.4, -2.0])  # the second is clipped

    def test_invalid(self):
        with pytest.raises(ValueError, match="gain must be positive"):
            EnergySwingUpController(gain=0.0)

    @pytest.mark.slow
    def test_reaches_goal_from_pendulum_starts(self):
        # 32 episodes of Pendulum-v1's own start distribution (theta ~ U[-pi, pi], theta_dot ~ U[-1, 1])
        env = TransformedEnv(
            SerialEnv(32, lambda: GymEnv("Pendulum-v1")), Compose(DoubleToFloat(), BoxGoalDistance(*GOAL))
        )
        env.set_seed(0)
        with torch.no_grad():
            ro = env.rollout(200, EnergySwingUpController(), break_when_any_done=False)
        d = ro["next", "goal_distance"].squeeze(-1)
        reached = (d == 0).any(-1)
        assert bool(reached.all()), f"{int((~reached).sum())} of 32 never reached G"
        assert bool((d[:, -20:] == 0).all())  # and stays there
