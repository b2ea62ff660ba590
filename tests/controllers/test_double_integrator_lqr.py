"""DoubleIntegratorLQR: the shared LQR design is lqr_gain's, and its pieces agree with the controllers built by hand."""

from __future__ import annotations

import pytest
import torch

from torchrl_multicalf.controllers.double_integrator_lqr import DoubleIntegratorLQR
from torchrl_multicalf.controllers.lqr import lqr_gain
from torchrl_multicalf.controllers.lqr_certificate import LQRCertificate
from torchrl_multicalf.envs.linear_system import double_integrator


def test_the_design_is_lqr_gains_on_the_double_integrator():
    lqr = DoubleIntegratorLQR(dt=0.05, r=0.3)
    A, B = double_integrator(0.05)
    K, P = lqr_gain(A, B, R=torch.eye(1, dtype=torch.float64) * 0.3)
    assert torch.equal(lqr.A, A) and torch.equal(lqr.B, B)
    assert torch.equal(lqr.K, K) and torch.equal(lqr.P, P)
    assert lqr.K.dtype == lqr.P.dtype == torch.float64


def test_controller_value_and_certificate():
    lqr = DoubleIntegratorLQR(dt=0.1, r=0.1)
    x = torch.tensor([[0.5, -0.2], [2.0, 1.0]])
    c = [1.0, 0.5]
    torch.testing.assert_close(lqr.controller().control(x), -(x @ lqr.K.float().T), rtol=0, atol=0)
    shifted = lqr.controller(target=c, u_max=0.5).control(x)
    torch.testing.assert_close(shifted, (-((x - torch.tensor(c)) @ lqr.K.float().T)).clamp(-0.5, 0.5), rtol=0, atol=0)
    e = x - torch.tensor(c)
    expected = -((e @ lqr.P.float()) * e).sum(-1, keepdim=True)
    torch.testing.assert_close(lqr.value(center=c).value(x), expected, rtol=0, atol=0)
    cert = lqr.certificate(w_max=0.005, goal_radius=0.2, horizon=400)
    ref = LQRCertificate(lqr.A, lqr.B, lqr.K, w_max=0.005, goal_radius=0.2, horizon=400)
    assert [cert.beta(1.0, t) for t in range(0, 400, 37)] == [ref.beta(1.0, t) for t in range(0, 400, 37)]


@pytest.mark.parametrize(
    ("kwargs", "message"), [({"dt": 0.0}, "dt must be > 0; got 0.0"), ({"r": -1}, "r must be > 0; got -1")]
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError) as info:
        DoubleIntegratorLQR(**kwargs)
    assert str(info.value) == f"DoubleIntegratorLQR: {message}."
