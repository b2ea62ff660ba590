"""Constrained-RL (Lagrangian) losses and transforms: the CALF wrapper's PPO-Lagrangian and TD3-Lagrangian baselines.

The constrained problem: maximise the return subject to :math:`P(\\text{the episode ends outside the goal set}) \\le
\\epsilon`, with a binary terminal cost (:class:`TerminalCost`), a time-aware observation (:class:`TimeFraction`),
and a multiplier :math:`\\lambda` updated by projected gradient ascent (:class:`LagrangeMultiplier`) that weighs the
cost in :class:`PPOLagrangianLoss` and :class:`TD3LagrangianLoss`. The maths is in :mod:`.functional`.

What exists and what we reuse (checked against torchrl 0.14.1): TorchRL has no constrained-RL objective. No loss
in ``torchrl.objectives`` takes a cost or a multiplier (``CQLLoss(with_lagrange=True)`` tunes its own
conservative-gap weight; ``ExponentialQuadraticCost`` is PILCO's saturating state cost), and no transform writes a
terminal cost. It has the env side of safe RL: ``SafetyGymnasiumEnv``/``SafetyGymnasiumWrapper`` write
Safety-Gymnasium's per-step ``"cost"`` as an observation entry, and :class:`TerminalCost` uses the same key and
placement. The rest is TorchRL's: ``ClipPPOLoss`` and ``TD3Loss`` do PPO and TD3 (the two losses subclass them and
add only the cost terms, so one ``SoftUpdate``, one ``make_value_estimator`` and TorchRL's ``set_keys`` cover
everything), ``GAE`` computes the cost advantage, a ``ReplayBuffer`` on a ``LazyTensorStorage`` is the FIFO of
initial observations, and ``StepCounter``, ``UnaryTransform`` and ``CatTensors`` make the time-aware observation
(TorchRL has no single transform for it; :class:`TimeFraction` composes those three). Outside TorchRL, OmniSafe
(``omnisafe.common.lagrange.Lagrange``: Adam on :math:`-\\lambda (J_C - \\epsilon)`; ``PIDLagrangian``), FSRL (on
Tianshou) and OpenAI's safety-starter-agents implement PPO-Lagrangian and off-policy Lagrangian agents, each inside
its own training stack; none builds on TorchRL's losses, and the published baseline's rule is plain projected ascent
on :math:`\\lambda`, not an optimiser. So we write the multiplier, the terminal cost and the two thin loss
subclasses.
"""

from __future__ import annotations

from torchrl_multicalf.objectives import functional
from torchrl_multicalf.objectives.multiplier import LagrangeMultiplier
from torchrl_multicalf.objectives.ppo_lagrangian import PPOLagrangianLoss
from torchrl_multicalf.objectives.td3_lagrangian import TD3LagrangianLoss
from torchrl_multicalf.objectives.terminal_cost import TerminalCost
from torchrl_multicalf.objectives.time_fraction import TimeFraction

__all__ = [
    "LagrangeMultiplier",
    "PPOLagrangianLoss",
    "TD3LagrangianLoss",
    "TerminalCost",
    "TimeFraction",
    "functional",
]
