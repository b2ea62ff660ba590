"""TD3-Lagrangian: TorchRL's ``TD3Loss`` for the reward critics, a sigmoid cost critic, and the multiplier."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn.functional as F
from tensordict import TensorDictBase, TensorDictParams
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs.utils import step_mdp
from torchrl.objectives import TD3Loss

from torchrl_multicalf.objectives.functional import cost_critic_target
from torchrl_multicalf.objectives.multiplier import LagrangeMultiplier

__all__ = ["TD3LagrangianLoss"]


class TD3LagrangianLoss(TD3Loss):
    r"""TorchRL's TD3 loss for the twin reward critics, plus a cost critic and the actor's Lagrangian objective.

    .. math::

        \mathcal L_{Q_C} &= \mathrm{BCE}\big(\sigma(\ell_C(s, a)),\ y\big), \qquad
            y = \min\big(1,\ c + (1 - d)\, \sigma(\ell_C'(s', \pi'(s')))\big) \\
        \mathcal L_\pi &= -\big(Q_R(s, \pi(s)) - \lambda\, \sigma(\ell_C(s, \pi(s)))\big) \\
        \lambda &\leftarrow \operatorname{clip}\big(\lambda + \eta\,(\overline{\sigma(\ell_C(s_0, \pi(s_0)))}
            - \epsilon),\ 0,\ \lambda_{\max}\big)

    The cost critic :math:`Q_C = \sigma(\ell_C)` estimates the probability that the episode ends outside the goal
    set (with :class:`~torchrl_multicalf.objectives.TerminalCost`'s binary terminal cost): a network writing the
    logit :math:`\ell_C` under the ``cost_logit`` key, trained with binary cross-entropy on its bootstrapped target
    with :math:`\gamma_C = 1` and no bootstrap at any episode end, :math:`d` = ``done`` (terminated or truncated;
    :func:`~torchrl_multicalf.objectives.functional.cost_critic_target`). :math:`\pi'` and :math:`\ell_C'` are
    the target actor and cost critic (the current ones when ``delay_actor``/``delay_qvalue`` is off), with no
    target-policy smoothing noise on the cost side.

    Everything TD3 does is :class:`~torchrl.objectives.TD3Loss`'s: :meth:`value_loss` is its twin-critic loss on
    rewards multiplied by ``reward_scale`` (the published baseline uses ``0.01``), and :meth:`actor_loss` is its
    actor loss plus :math:`\lambda\, Q_C(s, \pi(s))` (the cost critic detached). One
    :class:`~torchrl.objectives.SoftUpdate` on this loss updates every target network, the cost critic's included;
    the critic optimiser takes ``qvalue_network_params`` and ``cost_qvalue_network_params``.

    The multiplier (:class:`~torchrl_multicalf.objectives.LagrangeMultiplier`, a child module, in ``state_dict()``)
    is updated by :meth:`update_multiplier` from the cost critic's estimate on the initial observations of the last
    ``fifo_size`` episodes, which :meth:`record_initial_observations` takes from each collected batch
    (``InitTracker``'s ``is_init`` marks them). They are kept in :attr:`initial_observations`, a TorchRL
    ``ReplayBuffer`` on a ``LazyTensorStorage`` (a FIFO: its writer overwrites the oldest entry); it is not part
    of ``state_dict()`` (``loss.initial_observations.state_dict()`` saves it).

    Off-policy cost-critic estimates are known to be poor and :math:`\lambda` to oscillate or grow monotonically
    (the published note): log :math:`\lambda` (``lagrange_multiplier`` in the output) and the estimate.

    Args:
        actor_network (TensorDictModule): the deterministic actor, as for ``TD3Loss``.
        qvalue_network (TensorDictModule): the reward critic, as for ``TD3Loss`` (copied ``num_qvalue_nets`` times).
        cost_qvalue_network (TensorDictModule): the cost critic, reading the same keys as a Q-function (e.g.
            ``["action", "observation"]``) and writing the logit :math:`\ell_C` under ``cost_logit``
            (``"cost_logit"``). Its parameters are used as they are (not copied), like the actor's.

    Keyword Args:
        multiplier (LagrangeMultiplier, optional): :math:`\lambda`. Defaults to ``None``: a new
            ``LagrangeMultiplier()`` with the published defaults.
        reward_scale (float): the factor on the reward for the reward critics, ``> 0``. Defaults to ``1.0``.
        fifo_size (int): how many episodes' initial observations the multiplier's estimate uses. Defaults to ``20``.
        **kwargs: ``TD3Loss``'s keyword arguments (``action_spec`` or ``bounds``, ``num_qvalue_nets``,
            ``policy_noise``, ``noise_clip``, ``loss_function``, ``delay_actor``, ``delay_qvalue``, ...).

    Examples:
        >>> from tensordict import TensorDict
        >>> from torch import nn
        >>> from torchrl.data import Bounded
        >>> from torchrl.modules import MLP, Actor, ValueOperator
        >>> from torchrl.objectives import SoftUpdate
        >>> _ = torch.manual_seed(0)
        >>> actor = Actor(nn.Sequential(nn.Linear(2, 1), nn.Tanh()), in_keys=["observation"])
        >>> qvalue = ValueOperator(MLP(in_features=3, out_features=1, num_cells=[8]), in_keys=["observation", "action"])
        >>> cost_qvalue = ValueOperator(MLP(in_features=3, out_features=1, num_cells=[8]),  # MLP: cat(inputs)
        ...                             in_keys=["observation", "action"], out_keys=["cost_logit"])
        >>> loss = TD3LagrangianLoss(actor, qvalue, cost_qvalue, action_spec=Bounded(-1.0, 1.0, shape=(1,)),
        ...                          reward_scale=0.01)
        >>> loss.make_value_estimator(gamma=0.99)
        >>> updater = SoftUpdate(loss, tau=0.005)          # the reward critics', the actor's and the cost critic's
        >>> done = torch.tensor([[False], [True], [False], [True]])
        >>> batch = TensorDict(observation=torch.randn(4, 2), action=torch.rand(4, 1) * 2 - 1,
        ...                    is_init=torch.tensor([[True], [False], [True], [False]]),
        ...                    next=TensorDict(observation=torch.randn(4, 2), reward=torch.randn(4, 1), done=done,
        ...                                    terminated=torch.zeros(4, 1, dtype=torch.bool),   # both truncated
        ...                                    cost=torch.tensor([[0.0], [1.0], [0.0], [0.0]]), batch_size=[4]),
        ...                    batch_size=[4])
        >>> out = loss(batch)
        >>> sorted(k for k in out.keys() if k.startswith("loss_"))
        ['loss_actor', 'loss_cost_qvalue', 'loss_qvalue']
        >>> out["cost_target_value"][[1, 3]].tolist()     # no bootstrap where done: the cost itself
        [1.0, 0.0]
        >>> loss.record_initial_observations(batch)       # two episodes start in this batch
        2
        >>> estimate = float(loss.initial_cost_estimate())   # mean Q_C(s_0, pi(s_0)) over them
        >>> lam = loss.update_multiplier()                   # 0 + 0.1 * (estimate - 0.05), projected on [0, 1e4]
        >>> abs(lam - max(0.0, 0.1 * (estimate - 0.05))) < 1e-7
        True
    """

    @dataclass
    class _AcceptedKeys(TD3Loss._AcceptedKeys):
        """The ``TD3Loss`` keys, and the cost's.

        Attributes:
            cost (NestedKey): the step's cost, read under ``"next"``. Defaults to ``"cost"``.
            cost_logit (NestedKey): the cost critic's output, the logit of :math:`Q_C`. Defaults to ``"cost_logit"``.
            is_init (NestedKey): ``InitTracker``'s first-step flag. Defaults to ``"is_init"``.
        """

        cost: NestedKey = "cost"
        cost_logit: NestedKey = "cost_logit"
        is_init: NestedKey = "is_init"

    default_keys = _AcceptedKeys
    tensor_keys: _AcceptedKeys
    cost_qvalue_network: TensorDictModuleBase
    cost_qvalue_network_params: TensorDictParams
    target_cost_qvalue_network_params: TensorDictParams
    out_keys = [
        *TD3Loss.out_keys,
        "state_action_cost_actor",
        "loss_cost_qvalue",
        "pred_cost_value",
        "cost_target_value",
        "lagrange_multiplier",
    ]

    def __init__(
        self,
        actor_network: TensorDictModuleBase,
        qvalue_network: TensorDictModuleBase,
        cost_qvalue_network: TensorDictModuleBase,
        *,
        multiplier: LagrangeMultiplier | None = None,
        reward_scale: float = 1.0,
        fifo_size: int = 20,
        **kwargs: Any,
    ) -> None:
        if not isinstance(cost_qvalue_network, TensorDictModuleBase):
            raise TypeError(
                "cost_qvalue_network must be a TensorDictModule writing the cost logit, e.g. ValueOperator(mlp, "
                "in_keys=['observation', 'action'], out_keys=['cost_logit']); "
                f"got {type(cost_qvalue_network).__name__}."
            )
        if multiplier is not None and not isinstance(multiplier, LagrangeMultiplier):
            raise TypeError(f"multiplier must be a LagrangeMultiplier or None; got {type(multiplier).__name__}.")
        if (
            isinstance(reward_scale, bool)
            or not isinstance(reward_scale, (int, float))
            or not (reward_scale > 0 and math.isfinite(reward_scale))
        ):
            raise ValueError(f"reward_scale must be a positive finite float; got {reward_scale!r}.")
        if isinstance(fifo_size, bool) or not isinstance(fifo_size, int) or fifo_size < 1:
            raise ValueError(f"fifo_size must be a positive int (episodes); got {fifo_size!r}.")
        super().__init__(actor_network, qvalue_network, **kwargs)
        self.convert_to_functional(cost_qvalue_network, "cost_qvalue_network", create_target_params=self.delay_qvalue)
        if self.tensor_keys.cost_logit not in cost_qvalue_network.out_keys:
            raise ValueError(
                f"cost_qvalue_network writes {cost_qvalue_network.out_keys}, not the cost logit key "
                f"{self.tensor_keys.cost_logit!r}: give it out_keys=[{self.tensor_keys.cost_logit!r}]."
            )
        self.multiplier = LagrangeMultiplier() if multiplier is None else multiplier
        self.reward_scale = float(reward_scale)
        self.fifo_size = fifo_size
        #: The initial observations (the actor's in_keys) of the last ``fifo_size`` episodes seen.
        self.initial_observations = ReplayBuffer(storage=LazyTensorStorage(fifo_size))
        self._set_in_keys()

    def _set_in_keys(self) -> None:
        super()._set_in_keys()
        if "cost_qvalue_network_params" in self._modules:  # not yet while TD3Loss.__init__ runs
            extra = [("next", self.tensor_keys.cost), *self.cost_qvalue_network.in_keys]
            self._in_keys = list({*self.in_keys, *extra})

    def _cost_value(self, tensordict: TensorDictBase, params: TensorDictBase) -> torch.Tensor:
        """:math:`\\sigma(\\ell_C)` of ``tensordict``'s state-action pairs with ``params``, ``[*B, 1]``."""
        inputs = tensordict.select(*self.cost_qvalue_network.in_keys, strict=False).copy()
        with params.to_module(self.cost_qvalue_network, preserve_module_state=False):
            return torch.sigmoid(self.cost_qvalue_network(inputs).get(self.tensor_keys.cost_logit))

    def _act(self, tensordict: TensorDictBase, params: TensorDictBase) -> TensorDictBase:
        inputs = tensordict.select(*self.actor_network.in_keys, strict=False).copy()
        with params.to_module(self.actor_network, preserve_module_state=False):
            return self.actor_network(inputs)

    def value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """``TD3Loss.value_loss`` with the reward multiplied by ``reward_scale``."""
        if self.reward_scale != 1.0:
            key = ("next", self.tensor_keys.reward)
            tensordict = tensordict.copy()
            tensordict.set("next", tensordict.get("next").copy())
            tensordict.set(key, tensordict.get(key) * self.reward_scale)
        return super().value_loss(tensordict)

    def actor_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """``TD3Loss.actor_loss`` plus :math:`\\lambda\\, Q_C(s, \\pi(s))`, the cost critic detached."""
        loss_actor, metadata = super().actor_loss(tensordict)
        actions = self._act(tensordict, self.actor_network_params)
        cost_value = self._cost_value(actions, self.cost_qvalue_network_params.detach()).squeeze(-1)
        weights = self._maybe_get_priority_weight(tensordict)
        cost_term = self._reduce_loss(cost_value, tensordict=tensordict, weights=weights)
        metadata["state_action_cost_actor"] = cost_value.detach()
        return loss_actor + self.multiplier().detach() * cost_term, metadata

    def cost_value_loss(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, dict]:
        """The cost critic's binary cross-entropy on its target; returns ``(loss, metadata)`` like ``value_loss``."""
        keys = self.tensor_keys
        cost = tensordict.get(("next", keys.cost), None)
        done = tensordict.get(("next", keys.done), None)
        for key, value in ((keys.cost, cost), (keys.done, done)):
            if value is None:
                raise KeyError(f"the cost critic's target reads ('next', {key!r}), which the batch does not hold.")
        assert cost is not None and done is not None
        with torch.no_grad():
            next_actions = self._act(step_mdp(tensordict), self.target_actor_network_params)
            next_cost = self._cost_value(next_actions, self.target_cost_qvalue_network_params)
            target = cost_critic_target(cost.to(next_cost.dtype), done.to(torch.bool), next_cost)
        inputs = tensordict.select(*self.cost_qvalue_network.in_keys, strict=False).copy()
        with self.cost_qvalue_network_params.to_module(self.cost_qvalue_network, preserve_module_state=False):
            logit = self.cost_qvalue_network(inputs).get(keys.cost_logit)
        loss = F.binary_cross_entropy_with_logits(logit, target, reduction="none").squeeze(-1)
        weights = self._maybe_get_priority_weight(tensordict)
        loss = self._reduce_loss(loss, tensordict=tensordict, weights=weights)
        # [B], like TD3Loss's pred_value and target_value
        metadata = {
            "pred_cost_value": torch.sigmoid(logit).detach().squeeze(-1),
            "cost_target_value": target.squeeze(-1),
        }
        return loss, metadata

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """``TD3Loss``'s terms (the Lagrangian actor loss, the scaled reward critics) and the cost critic's."""
        out = super().forward(tensordict)
        loss_cost, metadata = self.cost_value_loss(tensordict)
        out.set("loss_cost_qvalue", loss_cost)
        for key, value in metadata.items():
            out.set(key, value)
        out.set("lagrange_multiplier", self.multiplier().detach().clone())
        return out

    @torch.no_grad()
    def record_initial_observations(self, batch: TensorDictBase) -> int:
        """Puts the initial observations of the episodes that start in ``batch`` into the FIFO; returns how many.

        The first steps are those flagged ``is_init``; the last dimension of ``batch`` is read as time (a
        collector's ``[*envs, T]`` batch), so the FIFO keeps the latest ``fifo_size`` starts.
        """
        key = self.tensor_keys.is_init
        if batch.get(key, None) is None:
            raise KeyError(
                f"the batch holds no {key!r} entry: add InitTracker() to the env, which flags each episode's "
                "first step."
            )
        if batch.ndim > 1:  # time first, so that the flattened batch is in time order
            batch = batch.permute(batch.ndim - 1, *range(batch.ndim - 1))
        flat = batch.reshape(-1)
        is_init = flat.get(key).reshape(flat.shape[0], -1).any(-1)
        starts = flat.select(*self.actor_network.in_keys)[is_init][-self.fifo_size :]
        if starts.shape[0]:
            self.initial_observations.extend(starts.to("cpu").clone())
        return int(starts.shape[0])

    @torch.no_grad()
    def initial_cost_estimate(self) -> torch.Tensor:
        """:math:`\\overline{Q_C(s_0, \\pi(s_0))}` over the FIFO's initial observations, a 0-d tensor."""
        if len(self.initial_observations) == 0:
            raise RuntimeError(
                "no initial observations recorded yet: call loss.record_initial_observations(batch) on collected "
                "batches (their is_init entries mark the episodes' first steps) before updating the multiplier."
            )
        starts = self.initial_observations[:].to(self.max_action.device)
        actions = self._act(starts, self.actor_network_params)
        return self._cost_value(actions, self.cost_qvalue_network_params).mean()

    def update_multiplier(self) -> float:
        """One multiplier step from :meth:`initial_cost_estimate`; returns :math:`\\lambda`."""
        return self.multiplier.update(self.initial_cost_estimate())
