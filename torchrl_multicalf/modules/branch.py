"""One branch of Multi-CALF: an actor and its critic, run on their own selection of the input."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key

__all__ = ["TensorDictBranch", "check_module", "single_out_key"]


def single_out_key(value: TensorDictModuleBase, name: str) -> NestedKey:
    """The one out_key of a critic, unravelled; ``ValueError`` naming ``name`` otherwise."""
    out_keys = list(value.out_keys)
    if len(out_keys) != 1:
        raise ValueError(
            f"{name} must write exactly one out_key (its value); got out_keys={out_keys}. "
            "Wrap a TensorDictSequential with selected_out_keys=[<value key>]."
        )
    return unravel_key(out_keys[0])


def check_module(module, name: str) -> None:
    """``TypeError`` naming ``name`` unless ``module`` is a ``TensorDictModuleBase``."""
    if not isinstance(module, TensorDictModuleBase):
        raise TypeError(
            f"{name} must be a tensordict.nn.TensorDictModuleBase (e.g. a TensorDictModule); "
            f"got {type(module).__name__}."
        )


class TensorDictBranch:
    """One branch of Multi-CALF: an actor (optional) then its critic, run on a private selection of the input.

    It holds references, not copies (the owner registers the modules), so weights updated in place
    are used at the next call. The branch reads only the keys its modules declare (so neither
    branch sees the other's action), and returns the action and the critic's value as tensors,
    with an error that names the module when one of them is not written.
    :class:`~torchrl_multicalf.MultiCALFModule` has two (base and alternative),
    :class:`~torchrl_multicalf.MultiCALFTransform` two (the base critic on the proposal, the
    alternative actor and critic).

    Args:
        name (str): ``"base"`` or ``"alt"`` (for messages and ``describe``).
        modules (TensorDictModuleBase): run in order; the last one is the critic.

    Keyword Args:
        action_key (NestedKey): the action entry. Defaults to ``"action"``.
        extra_inputs (sequence of NestedKey): keys to pass besides those the modules read first
            (e.g. the proposed action for a base critic without its actor). Defaults to ``()``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_multicalf.testing import ConstantActor, LinearValue
        >>> branch = TensorDictBranch("base", ConstantActor([2.0]), LinearValue([1.0, 0.0]))
        >>> action, value = branch(TensorDict(observation=torch.ones(3, 2), batch_size=[3]))
        >>> action.shape, value.flatten().tolist()
        (torch.Size([3, 1]), [1.0, 1.0, 1.0])
    """

    def __init__(self, name: str, *modules: TensorDictModuleBase, action_key: NestedKey = "action", extra_inputs=()):
        self.name = name
        self.modules = modules
        self.action_key = unravel_key(action_key)
        self.value_key = single_out_key(modules[-1], f"{name}_value")
        produced: set = set()
        keys: list = []
        for module in modules:
            keys += [unravel_key(k) for k in module.in_keys if unravel_key(k) not in produced]
            produced.update(unravel_key(k) for k in module.out_keys)
        keys += [unravel_key(k) for k in extra_inputs]
        self.in_keys = list(dict.fromkeys(keys))
        self._actor_desc = f"{name}_actor ({type(modules[0]).__name__})" if len(modules) > 1 else f"the {name} action"
        self._value_desc = f"{name}_value ({type(modules[-1]).__name__}, key {self.value_key!r})"

    def value_at(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        """The critic's value with ``action`` in place of any action in ``tensordict`` (e.g. a Q-function
        scoring another policy's action, as the ``"same_critic"`` comparator does).

        Examples:
            >>> from tensordict import TensorDict
            >>> from torchrl_multicalf.testing import LinearValue
            >>> q = TensorDictBranch("base", LinearValue([0.0, 0.0, 1.0], in_keys=["observation", "action"]))
            >>> td = TensorDict(observation=torch.ones(2, 2), action=torch.zeros(2, 1), batch_size=[2])
            >>> q.value_at(td, torch.full((2, 1), 3.0)).flatten().tolist()
            [3.0, 3.0]
        """
        inputs = tensordict.select(*[k for k in self.in_keys if k != self.action_key], strict=False)
        inputs.set(self.action_key, action)
        for module in self.modules:
            inputs = module(inputs)
        value = inputs.get(self.value_key, None)
        if value is None:
            raise KeyError(f"{self._value_desc} did not write its value key {self.value_key!r}.")
        return value

    def describe(self, role: str | None = None) -> dict[str, str]:
        """The names used in error messages for this branch's actor and critic, keyed ``"{role}_actor"`` and
        ``"{role}_value"`` (``role`` defaults to the branch's name; several base candidates share ``"base"``)."""
        role = self.name if role is None else role
        return {f"{role}_actor": self._actor_desc, f"{role}_value": self._value_desc}

    def __call__(self, tensordict: TensorDictBase) -> tuple[torch.Tensor, torch.Tensor]:
        branch = tensordict.select(*self.in_keys, strict=False)
        *actors, critic = self.modules
        for module in actors:
            branch = module(branch)
        # the action is checked before the critic runs: a Q-critic would otherwise fail inside TorchRL on the
        # missing action, with an error that names neither module nor key
        action = branch.get(self.action_key, None)
        if action is None:
            raise KeyError(
                f"{self._actor_desc} did not write the action key {self.action_key!r}; it wrote "
                f"{sorted(map(str, branch.keys(True, True)))}. Set the actor's out_keys (or the "
                "Multi-CALF action_key) so they agree."
            )
        branch = critic(branch)
        value = branch.get(self.value_key, None)
        if value is None:
            raise KeyError(f"{self._value_desc} did not write its value key {self.value_key!r}.")
        return action, value
