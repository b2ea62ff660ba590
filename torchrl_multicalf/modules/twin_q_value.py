"""State value ``V(s) = reduce_i Q_i(s, a)`` from TD3's twin critics, for Multi-CALF's base branch."""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule, TensorDictModuleBase
from tensordict.utils import NestedKey
from torch import nn
from torchrl.objectives import TD3Loss

__all__ = ["TwinQValue"]

Reduce = Literal["min", "mean", "max"]
_REDUCE = ("min", "mean", "max")


class TwinQValue(TensorDictModuleBase):
    """The value of a TD3 base policy, ``V(s) = reduce_i Q_i(s, a)`` with ``a`` the branch's action.

    Inside :class:`~torchrl_multicalf.MultiCALFModule` each branch runs its actor first, so the
    critic sees ``a = pi_b(s)`` and this module returns ``Q(s, pi_b(s))``, the value the paper uses.
    ``reduce="min"`` is the TD3 convention (clipped double-Q); the authors' research code used
    ``"max"``, which is the optimistic end and is offered for comparison only.

    Args:
        qvalue_networks (sequence of TensorDictModule): one module per critic, each mapping its
            ``in_keys`` (e.g. ``["action", "observation"]``) to one value. Its inner ``nn.Module``
            is called directly on the input tensors.

    Keyword Args:
        reduce (str): ``"min"``, ``"mean"`` or ``"max"`` over critics. Defaults to ``"min"``.
        out_key (NestedKey): where the value is written. Defaults to ``"state_action_value"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_multicalf.agents import make_td3_qvalue
        >>> torch.manual_seed(0)  # doctest: +ELLIPSIS
        <torch._C.Generator object at ...>
        >>> q1, q2 = make_td3_qvalue(3, 1, hidden_sizes=(4,)), make_td3_qvalue(3, 1, hidden_sizes=(4,))
        >>> td = TensorDict(observation=torch.ones(2, 3), action=torch.zeros(2, 1), batch_size=[2])
        >>> v_min = TwinQValue([q1, q2])(td.clone())["state_action_value"]
        >>> v_max = TwinQValue([q1, q2], reduce="max")(td.clone())["state_action_value"]
        >>> bool((v_min <= v_max).all()), v_min.shape
        (True, torch.Size([2, 1]))
    """

    def __init__(
        self,
        qvalue_networks: Sequence[TensorDictModule],
        *,
        reduce: Reduce = "min",
        out_key: NestedKey = "state_action_value",
    ) -> None:
        super().__init__()
        if reduce not in _REDUCE:
            raise ValueError(f"reduce must be one of {_REDUCE}; got {reduce!r}.")
        nets = list(qvalue_networks)
        if len(nets) < 1:
            raise ValueError("qvalue_networks must hold at least one critic; got none.")
        in_keys = list(nets[0].in_keys)
        for i, net in enumerate(nets):
            if list(net.in_keys) != in_keys:
                raise ValueError(
                    f"all critics must read the same in_keys; critic 0 reads {in_keys}, "
                    f"critic {i} reads {list(net.in_keys)}."
                )
            if len(net.out_keys) != 1:
                raise ValueError(f"each critic must write exactly one out_key; critic {i} writes {net.out_keys}.")
        self.qvalue_networks = nn.ModuleList(nets)
        self.reduce = reduce
        self.in_keys = in_keys
        self.out_keys = [out_key]

    @classmethod
    def from_td3_loss(
        cls,
        loss: TD3Loss,
        *,
        reduce: Reduce = "min",
        out_key: NestedKey = "state_action_value",
        live: bool = False,
    ) -> TwinQValue:
        """Builds the value from a trained :class:`~torchrl.objectives.TD3Loss`.

        ``TD3Loss`` trains stacked *copies* of the critic's parameters
        (``loss.qvalue_network_params``), not the module it was given; this reads those copies:
        detached clones by default, so later training does not change this module silently, or, with
        ``live=True``, views of the loss's own parameters, so the value follows every optimiser step
        (for a critic that guards the policy while it trains). A live value is for acting, not for
        gradients (the views are detached).

        Examples:
            >>> from torchrl.data import Bounded
            >>> from torchrl_multicalf.agents import make_td3_actor, make_td3_loss, make_td3_qvalue
            >>> spec = Bounded(-1.0, 1.0, shape=(1,))
            >>> loss, _ = make_td3_loss(
            ...     make_td3_actor(3, spec, hidden_sizes=(4,)), make_td3_qvalue(3, 1, hidden_sizes=(4,)), spec
            ... )
            >>> len(TwinQValue.from_td3_loss(loss).qvalue_networks)
            2
        """
        params = loss.qvalue_network_params.detach()
        n = params.batch_size[0] if params.batch_size else 1
        nets = []
        for i in range(n):
            net = copy.deepcopy(loss.qvalue_network)
            if live:  # the module's parameters become views of the loss's stacked ones (shared storage)
                params[i].to_module(net)
            else:
                TensorDict.from_module(net).data.copy_(params[i].data)
            nets.append(net)
        return cls(nets, reduce=reduce, out_key=out_key)

    def value(self, *inputs: torch.Tensor) -> torch.Tensor:
        """The combined critic value from the ``in_keys`` tensors (``forward`` without the tensordict)."""
        values = torch.stack([net.module(*inputs) for net in self.qvalue_networks], dim=0)  # type: ignore[operator]
        if self.reduce == "min":
            return values.amin(0)
        if self.reduce == "max":
            return values.amax(0)
        return values.mean(0)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.value(*[tensordict.get(key) for key in self.in_keys]))
        return tensordict
