"""The LQR design of the double integrator that the linear-system experiments share."""

from __future__ import annotations

import torch

from torchrl_multicalf.controllers.lqr import LQRController, lqr_gain
from torchrl_multicalf.controllers.lqr_certificate import LQRCertificate
from torchrl_multicalf.controllers.quadratic_value import QuadraticValue
from torchrl_multicalf.envs.linear_system import double_integrator

__all__ = ["DoubleIntegratorLQR"]


class DoubleIntegratorLQR:
    r"""LQR of the double integrator (``Q = I``, ``R = r I``): its controllers, values and certificate.

    The guarantee checks (``studies/guarantees/verify.py``), the K-policy experiment
    (``studies/k_policies/run.py``), guarded training (``studies/guarded_training/run.py``) and TD3 on the
    linear system (``scripts/train_td3.py``) all build their LQR pieces from one of these, so they
    run the same gain. The attributes ``A``, ``B`` (float64) are
    :func:`~torchrl_multicalf.envs.linear_system.double_integrator`'s system, ``K``,
    ``P`` (float64) :func:`~torchrl_multicalf.controllers.lqr_gain`'s solution.

    Args:
        dt (float): the time step. Defaults to ``0.1``.
        r (float): the control weight. Defaults to ``1.0``.

    Examples:
        >>> lqr = DoubleIntegratorLQR(dt=0.1, r=0.1)
        >>> [round(k, 3) for k in lqr.K.flatten().tolist()]
        [2.586, 3.443]
        >>> x = torch.tensor([1.0, 0.0])
        >>> lqr.controller().control(x).tolist() == (-(lqr.K.float() @ x)).tolist()
        True
        >>> shifted = torch.tensor([2.0, 0.0])  # the same error from the target [1, 0]
        >>> torch.equal(lqr.controller(target=[1.0, 0.0]).control(shifted), lqr.controller().control(x))
        True
        >>> torch.equal(lqr.value(center=[1.0, 0.0]).value(shifted), lqr.value().value(x))
        True
        >>> cert = lqr.certificate(goal_radius=0.1)  # noiseless: from distance 1, the goal is reached
        >>> cert.beta(1.0, 0), cert.beta(1.0, 200)
        (1.0, 0.0)
    """

    def __init__(self, dt: float = 0.1, r: float = 1.0) -> None:
        if not dt > 0:
            raise ValueError(f"DoubleIntegratorLQR: dt must be > 0; got {dt!r}.")
        if not r > 0:
            raise ValueError(f"DoubleIntegratorLQR: r must be > 0; got {r!r}.")
        self.dt, self.r = float(dt), float(r)
        self.A, self.B = double_integrator(self.dt)
        self.K, self.P = lqr_gain(self.A, self.B, R=torch.eye(1, dtype=torch.float64) * self.r)

    def controller(self, target=None, **kwargs) -> LQRController:
        """``u = -K (x - target)`` (towards the origin by default); ``kwargs`` go to
        :class:`~torchrl_multicalf.controllers.lqr.LQRController`."""
        return LQRController(self.K, target=target, **kwargs)

    def value(self, center=None, **kwargs) -> QuadraticValue:
        """The cost-to-go ``-(x - center)' P (x - center)``; ``kwargs`` go to
        :class:`~torchrl_multicalf.controllers.quadratic_value.QuadraticValue`."""
        return QuadraticValue(self.P, center=center, **kwargs)

    def certificate(self, **kwargs) -> LQRCertificate:
        """The closed loop's goal-reaching certificate; ``kwargs`` (``w_max``, ``goal_radius``, ``horizon``) go to
        :class:`~torchrl_multicalf.controllers.lqr_certificate.LQRCertificate`."""
        return LQRCertificate(self.A, self.B, self.K, **kwargs)
