"""The Lagrangian baseline's maths as pure tensor functions: the multiplier step, the mixed advantage, the cost target.

No TensorDict, no state, shape-checked. :class:`~torchrl_multicalf.objectives.LagrangeMultiplier`,
:class:`~torchrl_multicalf.objectives.PPOLagrangianLoss` and :class:`~torchrl_multicalf.objectives.TD3LagrangianLoss`
are thin shells around them, so each rule is written once.
"""

from __future__ import annotations

import torch

__all__ = ["cost_critic_target", "lagrangian_advantage", "multiplier_step"]


def _same_shape(**tensors: torch.Tensor) -> None:
    shapes = {name: tuple(t.shape) for name, t in tensors.items()}
    if len(set(shapes.values())) > 1:
        listed = ", ".join(f"{name} {list(shape)}" for name, shape in shapes.items())
        raise ValueError(f"expected tensors of one shape; got {listed}.")


def multiplier_step(
    multiplier: torch.Tensor,
    cost_estimate: torch.Tensor,
    epsilon: float,
    *,
    lr: float,
    lambda_max: float,
) -> torch.Tensor:
    r"""One step of projected gradient ascent on the Lagrange multiplier.

    .. math::

        \lambda \leftarrow \operatorname{clip}\big(\lambda + \eta\,(\hat J_C - \epsilon),\ 0,\ \lambda_{\max}\big)

    :math:`\hat J_C - \epsilon` is the gradient of the Lagrangian
    :math:`J_R - \lambda (J_C - \epsilon)` with respect to :math:`-\lambda`: the multiplier rises while the cost
    estimate exceeds the budget and falls (to 0 at least) while it is below.

    Args:
        multiplier (torch.Tensor): :math:`\lambda`, any shape.
        cost_estimate (torch.Tensor): :math:`\hat J_C`, broadcastable to ``multiplier``.
        epsilon (float): the budget :math:`\epsilon`.

    Keyword Args:
        lr (float): the step size :math:`\eta`.
        lambda_max (float): the upper end of the projection.

    Examples:
        >>> multiplier_step(torch.tensor(0.25), torch.tensor(0.75), 0.25, lr=0.5, lambda_max=10.0)
        tensor(0.5000)
        >>> multiplier_step(torch.tensor(0.0), torch.tensor(0.0), 0.05, lr=0.1, lambda_max=10.0)  # projected up to 0
        tensor(0.)
    """
    return (multiplier + lr * (cost_estimate - epsilon)).clamp(0.0, lambda_max)


def lagrangian_advantage(
    reward_advantage: torch.Tensor, cost_advantage: torch.Tensor, multiplier: torch.Tensor | float
) -> torch.Tensor:
    r"""The advantage PPO-Lagrangian maximises: the reward advantage less the weighted cost advantage, rescaled.

    .. math::

        A = \frac{A_R - \lambda A_C}{1 + \lambda}

    The division keeps the advantage on the scale of :math:`A_R` as :math:`\lambda` grows (Ray et al., 2019's
    Safety Gym baselines; OmniSafe's ``PPOLag``).

    Args:
        reward_advantage (torch.Tensor): :math:`A_R`.
        cost_advantage (torch.Tensor): :math:`A_C`, the same shape.
        multiplier (torch.Tensor or float): :math:`\lambda \ge 0`, a scalar.

    Examples:
        >>> lagrangian_advantage(torch.tensor([1.0, -2.0, 0.5]), torch.tensor([0.0, 1.0, -1.0]), 1.0)
        tensor([ 0.5000, -1.5000,  0.7500])
    """
    _same_shape(reward_advantage=reward_advantage, cost_advantage=cost_advantage)
    lam = torch.as_tensor(multiplier, dtype=reward_advantage.dtype, device=reward_advantage.device)
    if lam.numel() != 1:
        raise ValueError(f"multiplier must be a scalar; got shape {list(lam.shape)}.")
    return (reward_advantage - lam * cost_advantage) / (1.0 + lam)


def cost_critic_target(cost: torch.Tensor, done: torch.Tensor, next_cost_value: torch.Tensor) -> torch.Tensor:
    r"""The cost critic's bootstrapped target with :math:`\gamma_C = 1` and no bootstrap at any episode end.

    .. math::

        y = \min\big(1,\ c + (1 - d)\, Q_C'(s', \pi(s'))\big), \qquad d = \text{terminated} \lor \text{truncated}

    With the binary terminal cost (:class:`~torchrl_multicalf.objectives.TerminalCost`), :math:`c = 1` only where
    :math:`d` is true, so :math:`y` is a probability and the ``min`` never acts; it keeps a cost critic trained with
    binary cross-entropy on a valid target if another cost in :math:`[0, 1]` is given. A truncated step is an
    episode end like a terminated one: the constraint is on how the episode ends, so nothing follows it.

    Args:
        cost (torch.Tensor): :math:`c`, the step's cost, ``[*B, 1]``.
        done (torch.Tensor): :math:`d`, bool, the same shape.
        next_cost_value (torch.Tensor): :math:`Q_C'(s', \pi(s'))` in :math:`[0, 1]`, the same shape.

    Examples:
        >>> cost = torch.tensor([[1.0], [0.0], [0.0], [1.0]])
        >>> done = torch.tensor([[True], [True], [False], [True]])   # the last one: truncated outside the goal
        >>> cost_critic_target(cost, done, torch.full((4, 1), 0.5)).flatten().tolist()
        [1.0, 0.0, 0.5, 1.0]
    """
    _same_shape(cost=cost, done=done, next_cost_value=next_cost_value)
    if done.dtype != torch.bool:
        raise TypeError(f"done must be a bool tensor; got {done.dtype}.")
    return (cost + (~done).to(cost.dtype) * next_cost_value).clamp(0.0, 1.0)
