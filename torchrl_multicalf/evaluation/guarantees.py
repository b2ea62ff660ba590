"""Observed quantities that the paper's guarantees speak about, computed from batched rollouts."""

from __future__ import annotations

import torch

__all__ = ["empirical_cdf", "reaching_times"]


def reaching_times(goal_distance: torch.Tensor, d_star: float) -> torch.Tensor:
    r"""Per episode, the first step :math:`T` after which :math:`d_G(x_t) \le d^*` for every later step.

    Theorem 2 (C2)'s reaching time, observed over a finite horizon: episodes that are above
    :math:`d^*` at their last step get ``-1`` (not reached within the horizon). A NaN distance counts as outside
    the goal set (a state whose distance is unknown is not a reached one).

    Args:
        goal_distance (torch.Tensor): :math:`d_G(x_t)`, shape ``[N, T]`` (``t = 0..T-1``).
        d_star (float): the target distance.

    Examples:
        >>> d = torch.tensor([[3.0, 0.5, 2.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 2.0]])
        >>> reaching_times(d, 0.5).tolist()
        [3, 1, -1]
        >>> reaching_times(torch.tensor([[0.0, float("nan"), 0.0]]), 0.5).tolist()
        [2]
    """
    if goal_distance.shape[-1] == 0:
        raise ValueError(f"goal_distance must have at least one time step; got shape {list(goal_distance.shape)}.")
    above = ~(goal_distance <= d_star)  # NaN is above
    t = torch.arange(goal_distance.shape[-1], device=goal_distance.device).expand_as(above)
    last_above = torch.where(above, t, torch.full_like(t, -1)).amax(-1)
    times = last_above + 1
    return torch.where(above[..., -1], torch.full_like(times, -1), times)


def empirical_cdf(times: torch.Tensor, grid) -> list[float]:
    """Fraction of episodes with ``0 <= time <= g`` for each ``g`` of ``grid`` (unreached count as above).

    Examples:
        >>> empirical_cdf(torch.tensor([0, 2, 5, -1]), [0, 2, 10])
        [0.25, 0.5, 0.75]
    """
    reached = times >= 0
    return [float((reached & (times <= g)).double().mean()) for g in grid]
