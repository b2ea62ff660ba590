r"""Acceptance-probability schedules :math:`\rho_t` for Multi-CALF.

Theorem 1 needs :math:`\sum_t \rho_t < \infty`: then, by Borel-Cantelli, the base policy acts only
finitely often and the combined policy inherits the alternative's goal-reaching guarantee. Every
schedule here is summable by construction and reports that sum as :meth:`RelaxSchedule.total`, an
upper bound on the expected number of base actions per episode.
"""

from __future__ import annotations

import math
import warnings
from abc import ABC, abstractmethod

import torch

__all__ = ["GeometricRelax", "PolynomialRelax", "RelaxSchedule"]


def _is_real(value) -> bool:
    return not isinstance(value, bool) and isinstance(value, (int, float))


def _check_p_relax(p_relax: float) -> float:
    if not _is_real(p_relax) or not 0.0 <= p_relax <= 1.0:
        raise ValueError(f"p_relax must be a probability in [0, 1]; got {p_relax!r}.")
    return float(p_relax)


class RelaxSchedule(ABC):
    r"""Base class of summable acceptance probabilities :math:`\rho_t`.

    Subclasses implement :meth:`rho` (elementwise on an int64 step tensor, values in ``[0, 1]``; float64
    keeps the comparison with the coin exact, as this package's schedules do)
    and :meth:`total` (:math:`\sum_{t \ge 0} \rho_t`, finite).

    Examples:
        >>> class Finite(RelaxSchedule):
        ...     '''The base may act during the first 10 steps only.'''
        ...     def rho(self, step):
        ...         return (step < 10).to(torch.get_default_dtype())
        ...     def total(self):
        ...         return 10.0
        >>> Finite()(torch.tensor([0, 9, 10])).tolist()
        [1.0, 1.0, 0.0]
    """

    @abstractmethod
    def rho(self, step: torch.Tensor) -> torch.Tensor:
        """Acceptance probability at each step (same shape as ``step``)."""

    @abstractmethod
    def total(self) -> float:
        r""":math:`\sum_{t \ge 0} \rho_t`: bounds the expected number of base actions."""

    def __call__(self, step: torch.Tensor) -> torch.Tensor:
        if step.dtype.is_floating_point or step.dtype == torch.bool:
            raise TypeError(f"step must be an integer tensor; got dtype {step.dtype}.")
        return self.rho(step)

    def horizon(self, eps: float, *, max_steps: int = 10**9) -> int:
        r"""The first step :math:`t` with :math:`\rho_t < \varepsilon`: after it the base is (almost) never accepted.

        Found by doubling then bisection, so it assumes :math:`\rho_t` is non-increasing (true for
        every schedule here); subclasses with a closed form override it.

        Examples:
            >>> PolynomialRelax(p_relax=1.0, power=2.0).horizon(0.01)   # (t + 1)**-2 < 0.01 from t = 10 on
            10
        """
        if not _is_real(eps) or not 0.0 < eps <= 1.0:
            raise ValueError(f"eps must be in (0, 1]; got {eps!r}.")

        def below(t: int) -> bool:
            return bool(self(torch.tensor([t], dtype=torch.int64))[0] < eps)

        if below(0):
            return 0
        hi = 1
        while not below(hi):
            hi *= 2
            if hi > max_steps:
                raise ValueError(f"rho_t stays >= eps={eps} beyond max_steps={max_steps}.")
        lo = hi // 2  # not below at lo, below at hi
        while hi - lo > 1:
            mid = (lo + hi) // 2
            lo, hi = (lo, mid) if below(mid) else (mid, hi)
        return hi

    def survival(self, t: int, *, horizon: int = 100_000) -> float:
        r""":math:`\prod_{k \ge t} (1 - \rho_k)`: probability that the base never acts from step ``t`` on.

        This is Theorem 2 (C3)'s reaching-time distribution :math:`P(\mathcal{T}_{\bar\rho} \le t)`.
        The product is truncated at ``horizon`` steps.

        Examples:
            >>> round(GeometricRelax(p_relax=0.5, decay=0.5).survival(1), 4)
            0.5776
        """
        steps = torch.arange(t, t + horizon, dtype=torch.int64)
        rho = self(steps).to(torch.float64).clamp(0.0, 1.0)
        return float(torch.exp(torch.log1p(-rho).sum()))


def _zeta(power: float) -> float:
    s = torch.tensor(power, dtype=torch.float64)
    return float(torch.special.zeta(s, torch.ones((), dtype=torch.float64)))


class GeometricRelax(RelaxSchedule):
    r""":math:`\rho_t = p_\text{relax}\,\lambda^t`, the paper's schedule (Corollary 1).

    Keyword Args:
        p_relax (float): :math:`\rho_0`, in ``[0, 1]``. Defaults to ``0.8`` (the paper's value).
        decay (float): :math:`\lambda`, in ``[0, 1)``. Defaults to ``0.99`` (the paper's value).

    Examples:
        >>> relax = GeometricRelax(p_relax=0.8, decay=0.5)
        >>> relax(torch.tensor([0, 1, 2])).tolist()
        [0.8, 0.4, 0.2]
        >>> relax.total()
        1.6
        >>> GeometricRelax(decay=1.0)
        Traceback (most recent call last):
        ...
        ValueError: decay must be in [0, 1) for the acceptance probabilities to be summable (Theorem 1); got 1.0.
    """

    def __init__(self, p_relax: float = 0.8, decay: float = 0.99) -> None:
        self.p_relax = _check_p_relax(p_relax)
        if not _is_real(decay) or not 0.0 <= decay < 1.0:
            raise ValueError(
                f"decay must be in [0, 1) for the acceptance probabilities to be summable (Theorem 1); got {decay!r}."
            )
        self.decay = float(decay)

    def rho(self, step: torch.Tensor) -> torch.Tensor:
        # float64: at t = 1000 (p = 1, lambda = 0.999) a float32 rho is off by ~1e-5 relative, enough for a coin to
        # fall between it and the exact value; in float64 it is within ~1e-13 of the authors' running product
        return self.p_relax * torch.pow(self.decay, step.to(torch.float64))

    def total(self) -> float:
        return self.p_relax / (1.0 - self.decay)

    @classmethod
    def for_horizon_mean(cls, budget: float, horizon: int, *, p_relax: float = 1.0) -> GeometricRelax:
        r"""The schedule whose :math:`\rho_t` averages ``budget`` over a horizon of ``horizon`` steps.

        The CALF line's operating modes are budgets of this kind (a fraction of the horizon's steps at which
        the base may act; ``guarded`` 0.10 ... ``almost_open`` 0.95, with ``p_relax = 1``):
        :math:`\frac1T \sum_{t<T} p\,\lambda^t = p\,(1 - \lambda^T) / (T (1 - \lambda)) = b`. The mean is
        increasing in :math:`\lambda` (from :math:`p/T` at 0 to :math:`p` at 1), so the root is unique; it is
        found with SciPy's ``brentq`` to the last bits of a float64. Not :meth:`for_total`, which budgets the
        expected number of base actions over an unbounded episode: at :math:`T = 200` a budget of 0.35 of the
        horizon is :math:`\lambda = 0.98669`, while
        ``for_total(0.35 * 200)`` (70 expected base actions) is :math:`\lambda = 0.98571`.

        Args:
            budget (float): :math:`b`, in :math:`[p/T, p)`.
            horizon (int): :math:`T \ge 1`.

        Keyword Args:
            p_relax (float): :math:`\rho_0`. Defaults to ``1.0`` (the published modes).

        Examples:
            >>> relax = GeometricRelax.for_horizon_mean(0.35, 200)
            >>> round(relax.decay, 5), relax.p_relax, round(GeometricRelax.for_total(70, p_relax=1.0).decay, 5)
            (0.98669, 1.0, 0.98571)
            >>> round(GeometricRelax.for_horizon_mean(0.10, 1000).decay, 8)   # the published guarded mode, T = 1000
            0.99000043
            >>> GeometricRelax.for_horizon_mean(1.0, 200)
            Traceback (most recent call last):
            ...
            ValueError: budget must be in [p_relax/horizon, p_relax) = [0.005, 1) for a decay in [0, 1) ...; got 1.0.
        """
        p = _check_p_relax(p_relax)
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be a positive int; got {horizon!r}.")
        if not _is_real(budget) or not p / horizon <= budget < p:
            raise ValueError(
                f"budget must be in [p_relax/horizon, p_relax) = [{p / horizon:g}, {p:g}) for a decay in [0, 1) to "
                f"give it; got {budget!r}."
            )
        if budget == p / horizon:
            return cls(p_relax=p, decay=0.0)
        try:
            from scipy.optimize import brentq
        except ImportError as err:  # the core installs no SciPy
            raise ImportError(
                "GeometricRelax.for_horizon_mean solves for the decay with SciPy's brentq: pip install scipy (or the "
                "'experiments' extra)."
            ) from err

        def excess(decay: float) -> float:
            return p * (1.0 - decay**horizon) / (horizon * (1.0 - decay)) - budget

        # the mean at 1 - 1e-15 is within 1e-12 of p, above any budget < p that float64 separates from it
        root = float(brentq(excess, 0.0, 1.0 - 1e-15, xtol=1e-300, rtol=4 * 2.220446049250313e-16, maxiter=500))
        # brentq stops a few floats from the root: of it and its 8 neighbours on each side, the one whose mean is
        # nearest the budget (ties: the lower), so that the decay is the float64 whose mean is nearest the budget
        near = [root]
        for direction in (0.0, 1.0):
            d = root
            for _ in range(8):
                d = math.nextafter(d, direction)
                near.append(d)
        decay = min((d for d in near if 0.0 <= d < 1.0), key=lambda d: (abs(excess(d)), d))
        return cls(p_relax=p, decay=decay)

    @classmethod
    def for_total(cls, base_actions: float, *, p_relax: float = 0.8) -> GeometricRelax:
        r"""The schedule whose expected number of base actions per episode (over an unbounded episode) is
        ``base_actions``: :meth:`total` equals it.

        :math:`\sum_t p\,\lambda^t = p / (1 - \lambda)`, so :math:`\lambda = 1 - p / \text{base\_actions}`. For a
        fraction of a finite horizon (the CALF line's modes) use :meth:`for_horizon_mean`.

        Args:
            base_actions (float): the budget :math:`B \ge p_\text{relax}` (:meth:`total` equals it).

        Keyword Args:
            p_relax (float): :math:`\rho_0`. Defaults to ``0.8``.

        Examples:
            >>> relax = GeometricRelax.for_total(80, p_relax=0.8)
            >>> round(relax.decay, 6), round(relax.total(), 6), relax.horizon(0.01)
            (0.99, 80.0, 437)
            >>> GeometricRelax.for_total(0.5, p_relax=0.8)
            Traceback (most recent call last):
            ...
            ValueError: base_actions must be >= p_relax=0.8 (the first step alone may spend p_relax); got 0.5.
        """
        p = _check_p_relax(p_relax)
        if not _is_real(base_actions) or not math.isfinite(base_actions) or base_actions < p or base_actions <= 0:
            raise ValueError(
                f"base_actions must be >= p_relax={p} (the first step alone may spend p_relax); got {base_actions!r}."
            )
        return cls(p_relax=p, decay=1.0 - p / float(base_actions))

    @classmethod
    def for_budget(cls, base_actions: float, *, p_relax: float = 0.8) -> GeometricRelax:
        """The former name of :meth:`for_total` (expected base actions over an unbounded episode); it warns.

        Examples:
            >>> import warnings
            >>> with warnings.catch_warnings(record=True):
            ...     GeometricRelax.for_budget(80, p_relax=0.8).decay == GeometricRelax.for_total(80, p_relax=0.8).decay
            True
        """
        warnings.warn(
            "GeometricRelax.for_budget is now for_total (the expected base actions over an unbounded episode); "
            "a fraction of a finite horizon is for_horizon_mean(budget, horizon).",
            DeprecationWarning,
            stacklevel=2,
        )
        return cls.for_total(base_actions, p_relax=p_relax)

    def horizon(self, eps: float, *, max_steps: int = 10**9) -> int:
        """The first ``t`` with ``p_relax * decay**t < eps`` (closed form, checked at the boundary)."""
        if not _is_real(eps) or not 0.0 < eps <= 1.0:
            raise ValueError(f"eps must be in (0, 1]; got {eps!r}.")
        if self.p_relax < eps:
            return 0
        if self.decay == 0.0:
            return 1
        t = max(0, math.floor(math.log(eps / self.p_relax) / math.log(self.decay)))
        while self.p_relax * self.decay**t >= eps:  # floating-point boundary: step to the first one below
            t += 1
        while t > 0 and self.p_relax * self.decay ** (t - 1) < eps:
            t -= 1
        return t

    def corollary1_bound(self, t: int) -> float:
        r"""Corollary 1's lower bound on :math:`P(T \le t\,\tau_f)`, for ``t >= 1``.

        :math:`\exp\!\big(-\lambda^t p / ((1-\lambda)(1-\lambda^t p))\big)`.

        Examples:
            >>> relax = GeometricRelax(p_relax=0.5, decay=0.5)
            >>> round(relax.corollary1_bound(1), 4), relax.corollary1_bound(1) <= relax.survival(1)
            (0.5134, True)
        """
        if t < 1:
            raise ValueError(f"Corollary 1 holds for t >= 1; got t={t}.")
        x = self.decay**t * self.p_relax
        if x >= 1.0:
            return 0.0
        return math.exp(-x / ((1.0 - self.decay) * (1.0 - x)))

    def __repr__(self) -> str:
        return f"GeometricRelax(p_relax={self.p_relax}, decay={self.decay})"


class PolynomialRelax(RelaxSchedule):
    r""":math:`\rho_t = p_\text{relax}\,(t + 1)^{-\text{power}}`, summable for ``power > 1``.

    Its tail decays more slowly than the geometric schedule's: the base policy keeps a small
    chance to act late in long episodes.

    Keyword Args:
        p_relax (float): :math:`\rho_0`, in ``[0, 1]``. Defaults to ``0.8``.
        power (float): exponent, finite and ``> 1``. Defaults to ``2.0``.

    Examples:
        >>> relax = PolynomialRelax(p_relax=1.0, power=2.0)
        >>> relax(torch.tensor([0, 1, 3])).tolist()
        [1.0, 0.25, 0.0625]
        >>> round(relax.total(), 6)  # pi^2 / 6
        1.644934
        >>> PolynomialRelax(power=float("inf"))
        Traceback (most recent call last):
        ...
        ValueError: power must be in (1, inf) for the acceptance probabilities to be summable (Theorem 1); got inf.
    """

    def __init__(self, p_relax: float = 0.8, power: float = 2.0) -> None:
        self.p_relax = _check_p_relax(p_relax)
        if not _is_real(power) or not 1.0 < power < math.inf:
            raise ValueError(
                f"power must be in (1, inf) for the acceptance probabilities to be summable (Theorem 1); got {power!r}."
            )
        self.power = float(power)

    def rho(self, step: torch.Tensor) -> torch.Tensor:
        return self.p_relax * (step.to(torch.float64) + 1.0).pow(-self.power)

    @classmethod
    def for_budget(cls, base_actions: float, *, p_relax: float = 0.8) -> PolynomialRelax:
        r"""The schedule with :meth:`total` equal to ``base_actions``: solves :math:`p\,\zeta(\text{power}) = B`.

        Args:
            base_actions (float): the budget, ``> p_relax`` (:math:`\zeta > 1`).

        Keyword Args:
            p_relax (float): :math:`\rho_0`. Defaults to ``0.8``.

        Examples:
            >>> relax = PolynomialRelax.for_budget(1.644934, p_relax=1.0)
            >>> round(relax.power, 4), round(relax.total(), 5)
            (2.0, 1.64493)
        """
        p = _check_p_relax(p_relax)
        if not _is_real(base_actions) or not math.isfinite(base_actions) or p <= 0 or base_actions <= p:
            raise ValueError(f"base_actions must be finite and > p_relax={p}; got {base_actions!r}.")
        target = float(base_actions) / p
        lo, hi = 1.0 + 1e-12, 2.0
        while _zeta(hi) > target:
            hi *= 2.0
        for _ in range(200):  # zeta is decreasing on (1, inf): bisection
            mid = 0.5 * (lo + hi)
            lo, hi = (mid, hi) if _zeta(mid) > target else (lo, mid)
        return cls(p_relax=p, power=0.5 * (lo + hi))

    def total(self) -> float:
        # the Riemann zeta function zeta(power) = sum_{t >= 0} (t + 1)**-power, as Hurwitz zeta(power, 1)
        s = torch.tensor(self.power, dtype=torch.float64)
        return self.p_relax * float(torch.special.zeta(s, torch.ones((), dtype=torch.float64)))

    def __repr__(self) -> str:
        return f"PolynomialRelax(p_relax={self.p_relax}, power={self.power})"
