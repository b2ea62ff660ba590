"""LQR gain, controller and the closed-form certificate, against scipy and brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg
import torch

from torchrl_multicalf.controllers.lqr import LQRController, lqr_gain
from torchrl_multicalf.controllers.lqr_certificate import LQRCertificate
from torchrl_multicalf.envs.linear_system import LinearSystemEnv, double_integrator

R = torch.eye(1, dtype=torch.float64) * 0.1


def system():
    A, B = double_integrator(0.1)
    K, _ = lqr_gain(A, B, R=R)
    return A, B, K


class TestLqrGain:
    def test_matches_scipy_dare(self):
        A, B = double_integrator(0.1)
        P = scipy.linalg.solve_discrete_are(A.numpy(), B.numpy(), np.eye(2), R.numpy())
        K_ref = np.linalg.solve(R.numpy() + B.numpy().T @ P @ B.numpy(), B.numpy().T @ P @ A.numpy())
        K, P_ours = lqr_gain(A, B, R=R)
        assert np.allclose(K.numpy(), K_ref, atol=1e-9)
        assert np.allclose(P_ours.numpy(), P, atol=1e-8)


class TestLQRCertificate:
    def test_tau_f_matches_noiseless_worst_case(self):
        A, B, K = system()
        r_goal, d_max, d_star = 0.1, 1.5, 0.02
        cert = LQRCertificate(A, B, K, w_max=0.0, goal_radius=r_goal)
        # brute force: 7200 initial states on the circle |x0| = d_max + r_goal, noiseless closed loop
        angles = torch.linspace(0, 2 * math.pi, 7201, dtype=torch.float64)[:-1]
        x = (d_max + r_goal) * torch.stack([angles.cos(), angles.sin()], -1)
        A_cl = A - B @ K
        last_above = torch.zeros(len(angles), dtype=torch.int64)
        for t in range(400):
            above = (x.norm(dim=-1) - r_goal) > d_star
            last_above = torch.where(above, torch.full_like(last_above, t), last_above)
            x = x @ A_cl.T
        brute = int(last_above.max()) + 1
        assert cert.tau_f(d_max, d_star) == brute

    def test_beta_is_exact_for_the_worst_direction(self):
        A, B, K = system()
        cert = LQRCertificate(A, B, K, goal_radius=0.1)
        A_cl = A - B @ K
        for t in (1, 5, 20):
            P = torch.linalg.matrix_power(A_cl, t)
            _u, _s, vh = torch.linalg.svd(P)
            x0 = 1.6 * vh[0]  # |x0| = 1.5 + r_G along the top right-singular vector
            assert float((P @ x0).norm()) - 0.1 == pytest.approx(cert.beta(1.5, t), rel=1e-9)

    def test_bound_holds_on_noisy_trajectories(self):
        A, B, K = system()
        env = LinearSystemEnv(batch_size=[128], w_max=0.002, goal_radius=0.1)
        env.set_seed(0)
        cert = LQRCertificate(A, B, K, w_max=0.002, goal_radius=0.1)
        ro = env.rollout(150, LQRController(K))
        d = ro["next", "goal_distance"].squeeze(-1).double()
        d0 = ro["goal_distance"][:, 0, 0].double()
        bound = torch.stack([cert.betas(float(v))[1:151] for v in d0])
        assert bool((d <= bound + 1e-5).all())  # float32 simulation against a float64 bound

    def test_noise_too_large_for_goal(self):
        A, B, K = system()
        with pytest.raises(ValueError, match="not inside the goal ball"):
            LQRCertificate(A, B, K, w_max=0.01, goal_radius=0.1)


class TestLQRController:
    def test_control_towards_a_target(self):
        K = torch.tensor([[1.0, 2.0]])
        x = torch.tensor([[3.0, -1.0], [1.0, 0.0]])
        assert LQRController(K).control(x).tolist() == [[-1.0], [-1.0]]  # -K x
        ctrl = LQRController(K, target=torch.tensor([1.0, 0.0]), u_max=1.5)
        assert ctrl.control(x).tolist() == [[0.0], [0.0]]  # -K (x - c) = -(2 - 2), -(0)
        assert ctrl.control(torch.tensor([[-2.0, 1.0]])).tolist() == [[1.0]]  # -K [-3, 1] = 1
        assert ctrl.control(torch.tensor([[-5.0, 0.0]])).tolist() == [[1.5]]  # 6, clipped
        assert set(ctrl.state_dict()) == {"K", "target"}
        assert set(LQRController(K).state_dict()) == {"K"}  # no target: the state dict it always had

    def test_target_shape_is_checked(self):
        with pytest.raises(ValueError) as info:
            LQRController(torch.tensor([[1.0, 2.0]]), target=torch.zeros(3))
        assert str(info.value) == "LQRController: target must have shape (2,) (K is (1, 2)); got (3,)."
