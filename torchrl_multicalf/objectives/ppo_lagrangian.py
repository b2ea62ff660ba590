"""PPO-Lagrangian: TorchRL's ``ClipPPOLoss`` on the Lagrangian advantage, with a cost value head and its multiplier."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.utils import distance_loss
from torchrl.objectives.value import GAE

from torchrl_multicalf.objectives.functional import lagrangian_advantage
from torchrl_multicalf.objectives.multiplier import LagrangeMultiplier

__all__ = ["PPOLagrangianLoss"]


class PPOLagrangianLoss(ClipPPOLoss):
    r"""TorchRL's clipped PPO loss on the Lagrangian advantage, plus the cost value head's loss and its multiplier.

    .. math::

        A = \frac{A_R - \lambda A_C}{1 + \lambda}, \qquad
        A_C = \mathrm{GAE}_{\gamma_C = 1,\ \lambda_C}(c, V_C), \qquad
        \mathcal L_{V_C} = \kappa_C\, \ell\big(V_C(s),\ \hat V_C\big)

    (:func:`~torchrl_multicalf.objectives.functional.lagrangian_advantage`). Everything PPO does is
    :class:`~torchrl.objectives.ClipPPOLoss`'s: this class writes :math:`A` into the loss's advantage key and calls
    it. The reward advantage :math:`A_R` and value target come from the loss's own ``value_estimator`` (``GAE``,
    made with ``make_value_estimator``); the cost advantage :math:`A_C` and cost value target
    :math:`\hat V_C` from ``cost_value_estimator``, a TorchRL ``GAE`` on the cost with :math:`\gamma_C = 1`
    that bootstraps at no episode end (its ``terminated`` key is ``done``: a truncated episode has ended for the
    constraint). The forward computes whichever of the two is missing from its input, as ``ClipPPOLoss`` does;
    compute both on the whole batch before splitting it into minibatches (GAE needs the trajectories).

    The multiplier :math:`\lambda` (:class:`~torchrl_multicalf.objectives.LagrangeMultiplier`, a child module, in
    ``state_dict()``) is updated by :meth:`update_multiplier` from the mean cost of the episodes that end in a batch,
    once per batch (before its epochs).

    The output holds ``ClipPPOLoss``'s entries, ``loss_cost_critic`` and ``lagrange_multiplier`` (the
    :math:`\lambda` the advantage used); the loss to minimise is the sum of the ``loss_*`` entries. With
    ``normalize_advantage=True`` PPO standardises :math:`A`, which cancels the :math:`1 / (1 + \lambda)` scale and
    keeps the relative weight :math:`\lambda` of the two advantages.

    Args:
        actor_network (ProbabilisticTensorDictSequential): the policy, as for ``ClipPPOLoss``.
        critic_network (TensorDictModule): the reward value head, as for ``ClipPPOLoss``.
        cost_critic_network (TensorDictModule): the cost value head :math:`V_C`, writing the ``cost_value`` key
            (``"cost_state_value"``), e.g. ``ValueOperator(mlp, in_keys=["observation"],
            out_keys=["cost_state_value"])``. It is used as it is (not copied), like the reward head.

    Keyword Args:
        multiplier (LagrangeMultiplier, optional): :math:`\lambda`. Defaults to ``None``: a new
            ``LagrangeMultiplier()`` with the published defaults.
        cost_lmbda (float): the cost GAE's :math:`\lambda_C \in [0, 1]`. Defaults to ``0.95``.
        cost_critic_coeff (float, optional): :math:`\kappa_C`. Defaults to ``None``: the loss's ``critic_coeff``
            (``ClipPPOLoss``'s ``1.0`` when that is not given either).
        **kwargs: ``ClipPPOLoss``'s keyword arguments (``clip_epsilon``, ``entropy_coeff``, ``critic_coeff``,
            ``loss_critic_type``, ``normalize_advantage``, ...). The cost head's loss uses ``loss_critic_type``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from tensordict.nn import NormalParamExtractor, TensorDictModule
        >>> from torch import nn
        >>> from torchrl.modules import ProbabilisticActor, ValueOperator
        >>> _ = torch.manual_seed(0)
        >>> actor = ProbabilisticActor(
        ...     TensorDictModule(nn.Sequential(nn.Linear(2, 2), NormalParamExtractor()), ["observation"],
        ...                      ["loc", "scale"]),
        ...     in_keys=["loc", "scale"], distribution_class=torch.distributions.Normal, return_log_prob=True)
        >>> critic = ValueOperator(nn.Linear(2, 1), in_keys=["observation"])
        >>> cost_critic = ValueOperator(nn.Linear(2, 1), in_keys=["observation"], out_keys=["cost_state_value"])
        >>> loss = PPOLagrangianLoss(actor, critic, cost_critic, entropy_coeff=0.0)
        >>> loss.make_value_estimator(gamma=0.99, lmbda=0.95)
        >>> done = torch.tensor([[False], [False], [True], [False], [True]])
        >>> with torch.no_grad():  # what a collector gathers: two episodes, the second ends outside the goal
        ...     batch = actor(TensorDict(observation=torch.randn(5, 2), batch_size=[5]))
        >>> batch["next"] = TensorDict(observation=torch.randn(5, 2), reward=torch.randn(5, 1), done=done,
        ...                            terminated=done.clone(), cost=torch.tensor([[0.], [0.], [0.], [0.], [1.]]),
        ...                            batch_size=[5])
        >>> with torch.no_grad():  # once per batch: both advantages on whole trajectories
        ...     batch = loss.cost_value_estimator(loss.value_estimator(batch))
        >>> out = loss(batch)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_cost_critic', 'loss_critic', 'loss_entropy', 'loss_objective']
        >>> round(loss.update_multiplier(batch), 6)     # mean episode cost 0.5: 0 + 0.1 * (0.5 - 0.05)
        0.045
    """

    @dataclass
    class _AcceptedKeys(ClipPPOLoss._AcceptedKeys):
        """The ``ClipPPOLoss`` keys, and the cost's.

        Attributes:
            cost (NestedKey): the step's cost, read under ``"next"``. Defaults to ``"cost"``.
            cost_value (NestedKey): the cost value head's output. Defaults to ``"cost_state_value"``.
            cost_advantage (NestedKey): :math:`A_C`. Defaults to ``"cost_advantage"``.
            cost_value_target (NestedKey): :math:`\\hat V_C`. Defaults to ``"cost_value_target"``.
            episode_cost (NestedKey, optional): an episode's cost, read under ``"next"`` where ``done``.
                Defaults to ``None``: the ``cost`` key, which is the episode's cost for a terminal cost
                (:class:`~torchrl_multicalf.objectives.TerminalCost`); give ``RewardSum``'s key for a per-step cost.
        """

        cost: NestedKey = "cost"
        cost_value: NestedKey = "cost_state_value"
        cost_advantage: NestedKey = "cost_advantage"
        cost_value_target: NestedKey = "cost_value_target"
        episode_cost: NestedKey | None = None

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys

    def __init__(
        self,
        actor_network: Any,
        critic_network: Any,
        cost_critic_network: TensorDictModuleBase,
        *,
        multiplier: LagrangeMultiplier | None = None,
        cost_lmbda: float = 0.95,
        cost_critic_coeff: float | None = None,
        **kwargs: Any,
    ) -> None:
        if not isinstance(cost_critic_network, TensorDictModuleBase):
            raise TypeError(
                "cost_critic_network must be a TensorDictModule writing the cost value, e.g. "
                "ValueOperator(mlp, in_keys=['observation'], out_keys=['cost_state_value']); "
                f"got {type(cost_critic_network).__name__}."
            )
        if multiplier is not None and not isinstance(multiplier, LagrangeMultiplier):
            raise TypeError(f"multiplier must be a LagrangeMultiplier or None; got {type(multiplier).__name__}.")
        if isinstance(cost_lmbda, bool) or not isinstance(cost_lmbda, (int, float)) or not 0 <= cost_lmbda <= 1:
            raise ValueError(f"cost_lmbda must be a float in [0, 1] (the cost GAE's lambda); got {cost_lmbda!r}.")
        if cost_critic_coeff is not None and (
            isinstance(cost_critic_coeff, bool)
            or not isinstance(cost_critic_coeff, (int, float))
            or not (cost_critic_coeff >= 0 and math.isfinite(cost_critic_coeff))
        ):
            raise ValueError(f"cost_critic_coeff must be a finite float >= 0 or None; got {cost_critic_coeff!r}.")
        super().__init__(actor_network, critic_network, **kwargs)
        if cost_critic_coeff is None:
            critic_coeff = getattr(self, "critic_coeff", None)
            cost_critic_coeff = 1.0 if critic_coeff is None else float(critic_coeff)
        self.cost_critic_coeff = float(cost_critic_coeff)
        self.cost_lmbda = float(cost_lmbda)
        self.multiplier = LagrangeMultiplier() if multiplier is None else multiplier
        self.cost_critic_network = cost_critic_network
        self.cost_value_estimator = GAE(
            gamma=1.0, lmbda=self.cost_lmbda, value_network=cost_critic_network, vectorized=True
        )
        self._forward_cost_keys()
        self._set_in_keys()

    def _forward_cost_keys(self) -> None:
        keys = self.tensor_keys
        if keys.cost_value not in self.cost_critic_network.out_keys:
            raise ValueError(
                f"cost_critic_network writes {self.cost_critic_network.out_keys}, not the cost value key "
                f"{keys.cost_value!r}: give it out_keys=[{keys.cost_value!r}] or set_keys(cost_value=...)."
            )
        # gamma_C = 1 and no bootstrap at any episode end: the cost GAE's "terminated" is the done flag
        self.cost_value_estimator.set_keys(
            advantage=keys.cost_advantage,
            value_target=keys.cost_value_target,
            value=keys.cost_value,
            reward=keys.cost,
            done=keys.done,
            terminated=keys.done,
        )

    def _forward_value_estimator_keys(self, **kwargs: Any) -> None:
        super()._forward_value_estimator_keys(**kwargs)
        if "cost_value_estimator" in self._modules:
            self._forward_cost_keys()

    def _set_in_keys(self) -> None:
        super()._set_in_keys()
        if "cost_critic_network" in self._modules:
            extra = [("next", self.tensor_keys.cost), *self.cost_critic_network.in_keys]
            self._in_keys = list({*self.in_keys, *extra})

    @property
    def out_keys(self) -> list[NestedKey]:
        return [*super().out_keys, "loss_cost_critic", "lagrange_multiplier"]

    @out_keys.setter
    def out_keys(self, values: list[NestedKey]) -> None:
        self._out_keys = values

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The loss terms on a minibatch: ``ClipPPOLoss``'s on the Lagrangian advantage, and the cost head's."""
        keys = self.tensor_keys
        tensordict = tensordict.copy()  # shallow: the advantage written below does not reach the caller's batch
        if tensordict.get(keys.cost_advantage, None) is None:
            with torch.no_grad():
                self.cost_value_estimator(tensordict)
        reward_advantage = tensordict.get(keys.advantage, None)
        if reward_advantage is None:
            with torch.no_grad():
                self.value_estimator(
                    tensordict,
                    params=self._cached_critic_network_params_detached,
                    target_params=self.target_critic_network_params,
                )
            reward_advantage = tensordict.get(keys.advantage)
        lam = self.multiplier().detach().clone()
        tensordict.set(keys.advantage, lagrangian_advantage(reward_advantage, tensordict[keys.cost_advantage], lam))
        out = super().forward(tensordict)
        out.set("loss_cost_critic", self.loss_cost_critic(tensordict))
        out.set("lagrange_multiplier", lam)
        return out

    def loss_cost_critic(self, tensordict: TensorDictBase) -> torch.Tensor:
        """:math:`\\kappa_C\\, \\ell(V_C(s), \\hat V_C)`, reduced as the loss's other terms."""
        keys = self.tensor_keys
        target = tensordict.get(keys.cost_value_target, None)
        if target is None:
            raise KeyError(
                f"the cost value target {keys.cost_value_target!r} is not in the input: run "
                "loss.cost_value_estimator(batch) on the whole batch first."
            )
        inputs = tensordict.select(*self.cost_critic_network.in_keys).copy()
        value = self.cost_critic_network(inputs).get(keys.cost_value)
        loss = self.cost_critic_coeff * distance_loss(target, value, loss_function=self.loss_critic_type)
        return self._reduce_loss(loss, tensordict).squeeze(-1)

    @torch.no_grad()
    def episode_cost(self, batch: TensorDictBase) -> torch.Tensor | None:
        """The mean cost of the episodes that end in ``batch`` (a 0-d tensor), or ``None`` if none ends there."""
        keys = self.tensor_keys
        cost_key = keys.cost if keys.episode_cost is None else keys.episode_cost
        done = batch.get(("next", keys.done), None)
        cost = batch.get(("next", cost_key), None)
        for key, value in ((keys.done, done), (cost_key, cost)):
            if value is None:
                raise KeyError(f"the batch holds no ('next', {key!r}) entry: the episode cost needs it.")
        assert done is not None and cost is not None
        if done.shape != cost.shape:
            raise ValueError(
                f"('next', {cost_key!r}) has shape {list(cost.shape)} and ('next', {keys.done!r}) "
                f"{list(done.shape)}; expected one shape."
            )
        ended = cost[done.to(torch.bool)]
        if ended.numel() == 0:
            return None
        return ended.to(torch.float64).mean()

    def update_multiplier(self, batch: TensorDictBase) -> float:
        """One multiplier step from :meth:`episode_cost` of ``batch``; returns :math:`\\lambda`.

        A batch in which no episode ends leaves :math:`\\lambda` as it is (returned unchanged).
        """
        estimate = self.episode_cost(batch)
        if estimate is None:
            return float(self.multiplier())
        return self.multiplier.update(estimate)
