"""The Lagrange multiplier of a constrained-RL loss, updated by projected gradient ascent."""

from __future__ import annotations

import math

import torch
from torch import nn

from torchrl_multicalf.objectives.functional import multiplier_step

__all__ = ["LagrangeMultiplier"]


def _number(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise TypeError(f"{name} must be a number; got {value!r}.")
    return float(value)


class LagrangeMultiplier(nn.Module):
    r"""The multiplier :math:`\lambda` of the constraint :math:`J_C \le \epsilon`, updated by projected gradient ascent.

    .. math::

        \lambda \leftarrow \operatorname{clip}\big(\lambda + \eta\,(\hat J_C - \epsilon),\ 0,\ \lambda_{\max}\big)

    (:func:`~torchrl_multicalf.objectives.functional.multiplier_step`). The defaults are the CALF wrapper's
    Lagrangian baselines as published: :math:`\epsilon = 0.05` (at most 5% of the episodes end outside the goal
    set), :math:`\eta = 0.1`, :math:`\lambda \in [0, 10^4]`, starting at 0. The step is plain ascent on the value
    (the published rule), not an optimiser on a parameter (OmniSafe's ``Lagrange`` runs Adam on
    :math:`-\lambda (J_C - \epsilon)`, which adapts the step size).

    :math:`\lambda` is a buffer (``"value"``): it follows the module's device, and ``state_dict()`` and checkpoints
    carry it; it takes no gradient.

    Args:
        epsilon (float): the budget :math:`\epsilon \ge 0` on the cost estimate. Defaults to ``0.05``.

    Keyword Args:
        lr (float): the step size :math:`\eta > 0`. Defaults to ``0.1``.
        lambda_max (float): the upper end of the projection, ``> 0`` (``math.inf``: none). Defaults to ``1e4``.
        initial (float): the starting :math:`\lambda`, in ``[0, lambda_max]``. Defaults to ``0.0``.
        device (torch.device, optional): the buffer's device. Defaults to ``None``.

    Examples:
        >>> lam = LagrangeMultiplier()              # epsilon 0.05, lr 0.1, lambda in [0, 1e4], from 0
        >>> round(lam.update(0.55), 6)              # 0 + 0.1 * (0.55 - 0.05)
        0.05
        >>> round(lam.update(0.25), 6)              # 0.05 + 0.1 * 0.2
        0.07
        >>> round(lam.update(0.0), 6)               # 0.07 - 0.1 * 0.05
        0.065
        >>> lam()
        tensor(0.0650)
        >>> sorted(lam.state_dict())
        ['value']
    """

    value: torch.Tensor

    def __init__(
        self,
        epsilon: float = 0.05,
        *,
        lr: float = 0.1,
        lambda_max: float = 1e4,
        initial: float = 0.0,
        device: torch.device | str | None = None,
    ) -> None:
        super().__init__()
        raw = {"epsilon": epsilon, "lr": lr, "lambda_max": lambda_max, "initial": initial}
        epsilon, lr, lambda_max, initial = (_number(name, value) for name, value in raw.items())
        if not (epsilon >= 0 and math.isfinite(epsilon)):
            raise ValueError(f"epsilon must be a finite number >= 0 (the budget on the cost); got {raw['epsilon']!r}.")
        if not (lr > 0 and math.isfinite(lr)):
            raise ValueError(f"lr must be positive and finite; got {raw['lr']!r}.")
        if not lambda_max > 0:
            raise ValueError(f"lambda_max must be positive (math.inf for no upper bound); got {raw['lambda_max']!r}.")
        if not (0 <= initial <= lambda_max and math.isfinite(initial)):
            raise ValueError(f"initial must be in [0, lambda_max] = [0, {lambda_max!r}]; got {raw['initial']!r}.")
        self.epsilon, self.lr, self.lambda_max = epsilon, lr, lambda_max
        self.register_buffer("value", torch.tensor(initial, device=device))

    def forward(self) -> torch.Tensor:
        """The current :math:`\\lambda`, a 0-d tensor (detached: the buffer itself)."""
        return self.value

    @torch.no_grad()
    def update(self, cost_estimate: float | torch.Tensor) -> float:
        """One ascent step from ``cost_estimate`` (:math:`\\hat J_C`, a scalar); returns the new :math:`\\lambda`.

        Raises ``ValueError`` on a non-finite or non-scalar estimate (a NaN would otherwise stick in the buffer).
        """
        estimate = torch.as_tensor(cost_estimate, dtype=self.value.dtype, device=self.value.device).detach()
        if estimate.numel() != 1:
            raise ValueError(f"cost_estimate must be a scalar; got shape {list(estimate.shape)}.")
        if not bool(torch.isfinite(estimate)):
            raise ValueError(f"cost_estimate must be finite; got {float(estimate)!r}.")
        self.value.copy_(
            multiplier_step(self.value, estimate.reshape(()), self.epsilon, lr=self.lr, lambda_max=self.lambda_max)
        )
        return float(self.value)

    def extra_repr(self) -> str:
        return f"epsilon={self.epsilon}, lr={self.lr}, lambda_max={self.lambda_max}, value={float(self.value):.6g}"
