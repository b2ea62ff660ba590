"""LQRCertificate: the tabulated norms, beta, tau_f and the refusals, by hand and against numpy.

The double-integrator checks (tau_f against a brute-force worst case, beta along the worst direction, the bound on
noisy trajectories) live in tests/controllers/test_lqr.py, which docs/results/guarantees.md cites.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from torchrl_multicalf.controllers.lqr import lqr_gain
from torchrl_multicalf.controllers.lqr_certificate import LQRCertificate
from torchrl_multicalf.envs.linear_system import double_integrator

R = torch.eye(1, dtype=torch.float64) * 0.1


def system():
    A, B = double_integrator(0.1)
    K, _ = lqr_gain(A, B, R=R)
    return A, B, K


def scalar(a: float = 0.5, **kw) -> LQRCertificate:
    """``x' = a x + w``: no input (B = K = 0), so M_t = a**t."""
    return LQRCertificate(torch.tensor([[a]]), torch.zeros(1, 1), torch.zeros(1, 1), **kw)


def oscillating() -> np.ndarray:
    """A non-normal closed loop whose ||A^t|| rises and falls with period 3 (A^3 = -0.8**3 I)."""
    th, stretch = math.pi / 3, 4.0
    return 0.8 * np.array([[math.cos(th), -stretch * math.sin(th)], [math.sin(th) / stretch, math.cos(th)]])


class TestTabulation:
    def test_closed_loop_and_norms_match_numpy(self):
        A, B, K = system()
        cert = LQRCertificate(A, B, K, w_max=0.001, goal_radius=0.1, horizon=300)
        A_cl = A.numpy() - B.numpy() @ K.numpy()
        np.testing.assert_array_equal(cert.A_cl.numpy(), A_cl)
        assert cert.A_cl.dtype == torch.float64 and cert.M.shape == (301,)
        ref = np.array([np.linalg.norm(np.linalg.matrix_power(A_cl, t), 2) for t in range(301)])
        np.testing.assert_allclose(cert.M.numpy(), ref, rtol=1e-10, atol=1e-15)
        assert cert.M[0].item() == 1.0  # the identity
        w_bar = math.sqrt(2) * 0.001
        assert cert.w_bar == w_bar
        np.testing.assert_allclose(cert.noise.numpy(), w_bar * np.concatenate([[0.0], np.cumsum(ref[:-1])]), rtol=1e-10)

    def test_scalar_by_hand(self):
        cert = scalar(w_max=0.01, goal_radius=0.1, horizon=60)
        t = torch.arange(61, dtype=torch.float64)
        torch.testing.assert_close(cert.M, 0.5**t, rtol=1e-14, atol=0)
        # w_bar = 0.01 (n = 1) times sum_{k<t} 0.5**k = 2 (1 - 0.5**t)
        torch.testing.assert_close(cert.noise, 0.02 * (1 - 0.5**t), rtol=1e-12, atol=1e-15)
        assert (cert.goal_radius, cert.w_bar) == (0.1, 0.01)

    def test_w_bar_is_sqrt_n_times_w_max(self):
        A = torch.diag(torch.tensor([0.5, 0.25, 0.1]))
        cert = LQRCertificate(A, torch.zeros(3, 1), torch.zeros(1, 3), w_max=0.01, goal_radius=0.1)
        assert cert.w_bar == math.sqrt(3) * 0.01

    def test_accepts_lists_and_float32(self):
        from_lists = LQRCertificate([[0.5]], [[0.0]], [[0.0]], horizon=40)
        from_f32 = LQRCertificate(torch.tensor([[0.5]]), torch.zeros(1, 1), torch.zeros(1, 1), horizon=40)
        assert from_lists.M.dtype == from_f32.M.dtype == torch.float64
        assert torch.equal(from_lists.M, from_f32.M)


class TestBeta:
    def test_noiseless_docstring_values(self):
        cert = scalar(goal_radius=0.1)
        assert (cert.beta(0.9, 0), cert.beta(0.9, 1), cert.beta(0.9, 2), cert.beta(0.9, 4)) == pytest.approx(
            (0.9, 0.4, 0.15, 0.0), abs=1e-15
        )

    def test_with_noise_by_hand(self):
        # beta(0.9, t) = max(0, 0.5**t (0.9 + 0.1) + 0.02 (1 - 0.5**t) - 0.1) = max(0, 0.98 * 0.5**t - 0.08)
        cert = scalar(w_max=0.01, goal_radius=0.1)
        got = [cert.beta(0.9, t) for t in range(6)]
        assert got == pytest.approx([0.9, 0.41, 0.165, 0.0425, 0.0, 0.0], abs=1e-14)

    def test_is_never_negative(self):
        cert = scalar(goal_radius=0.1)
        assert cert.beta(0.0, 5) == 0.0 and bool((cert.betas(0.0) >= 0).all())
        assert cert.betas(0.0)[1:].max().item() == 0.0  # 0.5**t * 0.1 - 0.1 < 0 for t >= 1

    def test_times_past_the_horizon_use_the_last_entry(self):
        cert = scalar(a=0.9, w_max=0.001, goal_radius=0.1, horizon=200)
        assert cert.beta(1.0, 10**6) == cert.beta(1.0, 200) == float(cert.betas(1.0)[-1])
        assert cert.beta(1.0, 2.7) == cert.beta(1.0, 2)  # t is truncated to an int

    def test_betas_is_beta_at_every_t(self):
        A = torch.from_numpy(oscillating())
        cert = LQRCertificate(A, torch.zeros(2, 1), torch.zeros(1, 2), w_max=0.001, goal_radius=0.1, horizon=150)
        b = cert.betas(0.7)
        assert b.shape == (151,) and b.dtype == torch.float64
        assert b.tolist() == [cert.beta(0.7, t) for t in range(151)]


class TestTauF:
    def test_scalar_by_hand(self):
        assert scalar(goal_radius=0.1).tau_f(0.9, 0.05) == 3  # 0.5**t - 0.1 <= 0.05 from t = 3 on
        noisy = scalar(w_max=0.01, goal_radius=0.1)
        assert noisy.tau_f(0.9, 0.05) == 3  # beta = 0.165, 0.0425 at t = 2, 3
        assert noisy.tau_f(0.9, 0.01) == 4  # 0.0425 > 0.01 at t = 3, 0 at t = 4
        assert noisy.tau_f(0.9, 0.0425 + 1e-12) == 3 and noisy.tau_f(0.9, 0.0425 - 1e-12) == 4

    def test_at_least_one(self):
        cert = scalar(goal_radius=0.1)
        assert cert.tau_f(0.9, 1.0) == 1  # beta <= d* from t = 0 on, but tau_f counts from 1
        assert cert.tau_f(0.9, 0.4) == 1  # beta(0) = 0.9 > d*, beta(1) = 0.4 <= d*

    def test_last_crossing_not_the_first(self):
        # beta(1.0, t) = max(0, 1.1 M_t - 0.1) is below 0.05 at t = 9 and t = 12 but above at 13, 14; 0 at 15
        cert = LQRCertificate(torch.from_numpy(oscillating()), torch.zeros(2, 1), torch.zeros(1, 2), goal_radius=0.1)
        b = cert.betas(1.0).tolist()
        assert b[9] <= 0.05 and b[12] == 0.0 and b[13] > 0.05 and b[14] > 0.05 and b[15] == 0.0
        assert cert.tau_f(1.0, 0.05) == 15
        scan = next(t for t in range(1, len(b)) if all(v <= 0.05 for v in b[t:]))  # the definition, literally
        assert scan == 15


class TestRefusals:
    NOT_SCHUR = r"^the closed loop has not contracted within the horizon; is A - BK Schur stable\?$"

    def test_unstable_closed_loop(self):
        with pytest.raises(ValueError, match=self.NOT_SCHUR):
            scalar(a=1.0)
        with pytest.raises(ValueError, match=self.NOT_SCHUR):
            LQRCertificate(torch.eye(2) * 1.1, torch.zeros(2, 1), torch.zeros(1, 2))

    def test_stabilised_by_the_gain(self):
        # A = 1.1 alone is unstable; A - B K = 1.1 - 0.6 = 0.5 contracts
        cert = LQRCertificate(torch.tensor([[1.1]]), torch.ones(1, 1), torch.tensor([[0.6]]), horizon=60)
        assert cert.A_cl.item() == pytest.approx(0.5, abs=1e-15)

    def test_horizon_too_short_to_contract(self):
        with pytest.raises(ValueError, match=self.NOT_SCHUR):
            scalar(horizon=19)  # 0.5**19 = 1.9e-6 > 1e-6
        assert scalar(horizon=20).M.shape == (21,)  # 0.5**20 = 9.5e-7

    def test_noise_message(self):
        # ultimate bound 0.06 * sum_k 0.5**k = 0.12 >= 0.1
        with pytest.raises(ValueError) as info:
            scalar(w_max=0.06, goal_radius=0.1)
        assert str(info.value) == (
            "the noise's ultimate bound 0.12 is not inside the goal ball of radius 0.1: "
            "no certificate with this goal set."
        )
        assert scalar(w_max=0.04, goal_radius=0.1).noise[-1].item() == pytest.approx(0.08, abs=1e-15)
