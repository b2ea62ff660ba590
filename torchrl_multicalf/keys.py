"""Names of the per-env state and diagnostic entries that Multi-CALF writes under ``state_key``."""

from __future__ import annotations

import torch
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer

__all__ = [
    "COMMIT_KEYS",
    "DIAGNOSTIC_KEYS",
    "PER_CANDIDATE_STATE",
    "STATE_KEYS",
    "make_state_primer",
    "select_diagnostics",
    "state_keys",
    "state_shape",
    "state_specs",
]


def select_diagnostics(diagnostics=None) -> tuple[str, ...]:
    """The chosen diagnostics in :data:`DIAGNOSTIC_KEYS` order (``None``: all); ``ValueError`` on unknown names.

    Examples:
        >>> select_diagnostics(["rho", "use_base"])
        ('use_base', 'rho')
    """
    chosen = DIAGNOSTIC_KEYS if diagnostics is None else tuple(diagnostics)
    unknown = [d for d in chosen if d not in DIAGNOSTIC_KEYS]
    if unknown:
        raise ValueError(f"diagnostics must be a subset of {DIAGNOSTIC_KEYS}; got unknown names {unknown}.")
    return tuple(d for d in DIAGNOSTIC_KEYS if d in chosen)


def state_keys(commit: int = 1) -> tuple[str, ...]:
    """The state entries of a rule with ``commit`` (:data:`STATE_KEYS`, then :data:`COMMIT_KEYS` when ``commit > 1``).

    Examples:
        >>> state_keys(1) == STATE_KEYS, state_keys(10)[-2:]
        (True, ('commit_left', 'commit_choice'))
    """
    return STATE_KEYS + COMMIT_KEYS if commit > 1 else STATE_KEYS


#: Per-env state, read at the root and written to ``("next", state_key, name)``. With K base candidates
#: (:meth:`~torchrl_multicalf.MultiCALFModule.from_policies`) ``v_dagger_base`` and ``value_base_init`` have K
#: entries per env (one per candidate), the others one. ``episode_key`` (int64) identifies the episode for the
#: counter-based coins: the hash of its first observation's bits (:func:`~torchrl_multicalf.modules.rule.episode_key`).
STATE_KEYS: tuple[str, ...] = (
    "v_dagger_base",
    "v_dagger_alt",
    "step",
    "base_count",
    "value_base_init",
    "episode_key",
)
#: Per-step diagnostics, written at the root under ``state_key``.
DIAGNOSTIC_KEYS: tuple[str, ...] = (
    "use_base",
    "choice",
    "rho",
    "value_base",
    "value_alt",
    "uniform",
    "nonfinite",
    "action_base",
    "action_alt",
)
#: The state entries of a committing rule (``commit=k > 1``), after :data:`STATE_KEYS`: the base steps still
#: committed to, and the candidate committed to.
COMMIT_KEYS: tuple[str, ...] = ("commit_left", "commit_choice")
_INT_STATE = ("step", "base_count", "episode_key", *COMMIT_KEYS)
#: The state entries with one value per base candidate.
PER_CANDIDATE_STATE: tuple[str, ...] = ("v_dagger_base", "value_base_init")


def state_shape(name: str, num_bases: int = 1) -> tuple[int]:
    """The unbatched shape of state entry ``name``: ``(num_bases,)`` for the per-candidate ones, else ``(1,)``."""
    return (num_bases,) if name in PER_CANDIDATE_STATE else (1,)


def state_specs(
    device: torch.device | str | None = None,
    *,
    num_bases: int = 1,
    dtype: torch.dtype = torch.float32,
    commit: int = 1,
) -> dict[str, Unbounded]:
    """Unbatched specs of the state entries (``step``/``base_count`` int64; see :func:`state_shape`).

    Examples:
        >>> {k: tuple(v.shape) for k, v in state_specs(num_bases=3).items() if k != "episode_key"}
        {'v_dagger_base': (3,), 'v_dagger_alt': (1,), 'step': (1,), 'base_count': (1,), 'value_base_init': (3,)}
    """
    if isinstance(num_bases, bool) or not isinstance(num_bases, int) or num_bases < 1:
        raise ValueError(f"num_bases must be an int >= 1 (the number of base candidates); got {num_bases!r}.")
    return {
        name: Unbounded(
            shape=state_shape(name, num_bases),
            dtype=torch.int64 if name in _INT_STATE else dtype,
            device=device,
        )
        for name in state_keys(commit)
    }


def make_state_primer(
    state_key: NestedKey = "multicalf",
    *,
    extra_specs: dict | None = None,
    device: torch.device | str | None = None,
    num_bases: int = 1,
    dtype: torch.dtype = torch.float32,
    commit: int = 1,
) -> TensorDictPrimer:
    """A ``TensorDictPrimer`` registering Multi-CALF's state under ``state_key`` (zeros at reset).

    Args:
        state_key (NestedKey): the sub-tensordict holding the state. Defaults to ``"multicalf"``.

    Keyword Args:
        extra_specs (dict, optional): more unbatched entries to register under ``state_key``.
            Defaults to ``None``.
        device (torch.device, optional): spec device. Defaults to ``None``.
        num_bases (int): the number of base candidates. Defaults to ``1``.
        dtype (torch.dtype): the float entries' dtype (the critics'). Defaults to ``torch.float32``.
        commit (int): the rule's ``commit`` (``> 1`` adds :data:`COMMIT_KEYS`). Defaults to ``1``.

    Examples:
        >>> primer = make_state_primer()
        >>> sorted(primer.primers["multicalf"].keys())
        ['base_count', 'episode_key', 'step', 'v_dagger_alt', 'v_dagger_base', 'value_base_init']
    """
    specs = state_specs(device, num_bases=num_bases, dtype=dtype, commit=commit)
    if extra_specs:
        specs.update(extra_specs)
    return TensorDictPrimer(
        Composite({state_key: Composite(specs, device=device)}, device=device),
        default_value=0,
        expand_specs=True,
    )
