"""Names of the per-env state and diagnostic entries that Multi-CALF writes under ``state_key``."""

from __future__ import annotations

import torch
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer

__all__ = ["DIAGNOSTIC_KEYS", "STATE_KEYS", "make_state_primer"]

#: Per-env state, read at the root and written to ``("next", state_key, name)``.
STATE_KEYS: tuple[str, ...] = (
    "v_dagger_base",
    "v_dagger_alt",
    "step",
    "base_count",
    "value_base_init",
)
#: Per-step diagnostics, written at the root under ``state_key``.
DIAGNOSTIC_KEYS: tuple[str, ...] = (
    "use_base",
    "rho",
    "value_base",
    "value_alt",
    "uniform",
    "nonfinite",
    "action_base",
    "action_alt",
)
_INT_STATE = ("step", "base_count")


def state_specs(device: torch.device | str | None = None) -> dict[str, Unbounded]:
    """Unbatched specs of the state entries (shape ``(1,)``; ``step``/``base_count`` int64)."""
    return {
        name: Unbounded(shape=(1,), dtype=torch.int64 if name in _INT_STATE else torch.float32, device=device)
        for name in STATE_KEYS
    }


def make_state_primer(
    state_key: NestedKey = "multicalf",
    *,
    extra_specs: dict | None = None,
    device: torch.device | str | None = None,
) -> TensorDictPrimer:
    """A ``TensorDictPrimer`` registering Multi-CALF's state under ``state_key`` (zeros at reset).

    Args:
        state_key (NestedKey): the sub-tensordict holding the state. Defaults to ``"multicalf"``.

    Keyword Args:
        extra_specs (dict, optional): more unbatched entries to register under ``state_key``.
            Defaults to ``None``.
        device (torch.device, optional): spec device. Defaults to ``None``.

    Examples:
        >>> primer = make_state_primer()
        >>> sorted(primer.primers["multicalf"].keys())
        ['base_count', 'step', 'v_dagger_alt', 'v_dagger_base', 'value_base_init']
    """
    specs = state_specs(device)
    if extra_specs:
        specs.update(extra_specs)
    return TensorDictPrimer(
        Composite({state_key: Composite(specs, device=device)}, device=device),
        default_value=0,
        expand_specs=True,
    )
