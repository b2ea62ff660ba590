"""The options of the Multi-CALF rule, owned by one object that every user of the rule holds."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Literal

import torch

from torchrl_multicalf.functional import (
    IMPROVEMENTS,
    Comparator,
    _check_acceptance,
    _check_commit,
    _check_comparator,
    _check_improvement,
    _check_nu,
)
from torchrl_multicalf.schedules import GeometricRelax, RelaxSchedule

__all__ = ["COIN_KEYS", "CONFIG_KEYS", "MultiCALFOptions"]

#: What keys the counter-based coins of ``seed=`` (see :class:`MultiCALFOptions`).
COIN_KEYS: tuple[str, ...] = ("observation", "observation_and_index", "initial_value", "initial_value_and_index")
#: The keys :meth:`MultiCALFOptions.from_mapping` reads from a config block.
CONFIG_KEYS: tuple[str, ...] = (
    "p_relax",
    "decay",
    "budget",
    "nu",
    "improvement",
    "monotone_guard",
    "comparator",
    "coins",
    "seed",
    "coin_key",
    "commit",
    "acceptance",
    "value_clip",
)


@dataclasses.dataclass(frozen=True, eq=False)
class MultiCALFOptions:
    r"""The options of Algorithm 1, in one frozen object.

    :class:`~torchrl_multicalf.modules.rule.MultiCALFRule` holds one, and
    :class:`~torchrl_multicalf.MultiCALFModule`, :class:`~torchrl_multicalf.MultiCALFTransform` and
    :func:`~torchrl_multicalf.export_policy` hold their rule's (never a copy of its fields), so an option
    added here reaches all of them. Build it directly, from keyword arguments
    (``MultiCALFModule(..., nu=0.05)`` builds one), from a config mapping (:meth:`from_mapping`), or
    from another with :meth:`replace`.

    Keyword Args:
        relax (RelaxSchedule): :math:`\rho_t`. Defaults to ``GeometricRelax(0.8, 0.99)``.
        nu (float): the threshold :math:`\nu > 0` for updating :math:`v^\dagger` (Theorem 1's argument
            needs :math:`\nu > 0`: each update raises :math:`v^\dagger` by at least :math:`\nu`).
            Defaults to ``0.01``.
        improvement (str): ``"relative"`` or ``"paper"`` (see
            :func:`~torchrl_multicalf.functional.multicalf_select`). Defaults to ``"relative"``.
        monotone_guard (bool): :math:`\rho_t = 0` where :math:`V_b(s) < V_b(S_0)` (Theorem 2's
            condition). Defaults to ``False``.
        comparator (str or callable, optional): when a base candidate beats the alternative:
            ``"relative"`` / ``"paper"`` (the improvement ratios; giving one sets ``improvement``),
            ``"same_critic"`` (the candidate's own critic on both actions), ``"calf"`` (the CALF wrapper's: the
            base improved on its own best-seen value by ``nu``; the alternative's value is not read) or a callable
            ``(value_base, value_alt, v_dagger_base, v_dagger_alt) -> margin``. Defaults to ``None``:
            ``improvement``.
        seed (int, optional): counter-based coins
            (:func:`~torchrl_multicalf.modules.rule.counter_coins`). Defaults to ``None``.
        generator (torch.Generator, optional): draw the coins from this generator (eager only: a
            compiled policy refuses it, use ``seed``). Defaults to ``None``: the global RNG unless
            ``seed`` is given.
        coin_key (str): what the counter-based coins of ``seed`` are keyed by besides the seed and the
            step. ``"observation"`` (default): a hash of the bits of the episode's first observation
            (:func:`~torchrl_multicalf.modules.rule.episode_key`, kept in the ``episode_key`` state), so the
            same seed gives the same decisions in any process layout, batch size, batch order or collector
            (split batches included), whatever the critics' arithmetic, and episodes that start from the
            *same* observation see the *same* coins. ``"observation_and_index"``: also each env's flat
            position in the policy's batch, so identical initial observations get independent coins, and
            the decisions then depend on the batch layout (the same for the same ``num_envs`` and order,
            different in a multi-process collector that splits the batch). No key gives both: two episodes
            that start from one observation in envs the rule cannot tell apart are, to a layout-free key,
            one episode. ``"initial_value"`` / ``"initial_value_and_index"``: the key used before 2026-12,
            the float32 bits of :math:`V_b(S_0)` as the rule compares it (after ``value_clip``); kept to
            reproduce the results computed with it. It collides where a critic is flat or clipped (every
            episode at the clip shares one key) and a network's batch-size-dependent arithmetic changes
            it. Defaults to ``"observation"``.
        commit (int): an accepted base action commits the rule to that candidate for ``commit - 1``
            more steps (no coin; a non-finite value, or a fall below :math:`V(S_0)` under
            ``monotone_guard``, ends it), each counted as a base action. Theorem 1 still holds: the
            acceptances are finitely many and each brings at most ``commit`` base actions (expected
            base actions at most ``commit * relax.total()``). Defaults to ``1`` (the paper's rule).
        acceptance (str): how the candidate's win and the coin combine: ``"and"`` (Multi-CALF: the coin
            and the comparison) or ``"or"`` (the CALF wrapper: either; needs ``comparator="calf"`` and
            ``value_clip``). Defaults to ``"and"``.
        value_clip (float, optional): an upper bound on the base critic's values (the CALF wrapper clips
            at 0 on its control tasks). Defaults to ``None``.

    ``comparator="calf"`` is the CALF wrapper's comparison: the base wins where its critic improved on
    its own best-seen value by ``nu``; the alternative's value is not read. :meth:`calf_wrapper` builds
    that rule as published (``acceptance="or"``, ``value_clip=0``).

    Examples:
        >>> options = MultiCALFOptions(nu=0.05, seed=3)
        >>> options.replace(nu=0.1).nu, options.nu
        (0.1, 0.05)
        >>> MultiCALFOptions.from_mapping({"p_relax": 0.8, "budget": 250, "nu": 0.01, "seed": 0}).relax
        GeometricRelax(p_relax=0.8, decay=0.9968)
        >>> MultiCALFOptions(nu=0.0)
        Traceback (most recent call last):
        ...
        ValueError: nu must be a finite float > 0 (the threshold for updating the best-seen values v†; ...; got 0.0.
    """

    relax: RelaxSchedule = dataclasses.field(default_factory=GeometricRelax)
    nu: float = 0.01
    improvement: Literal["relative", "paper"] = "relative"
    monotone_guard: bool = False
    comparator: str | Comparator | None = None
    seed: int | None = None
    generator: torch.Generator | None = None
    coin_key: Literal["observation", "observation_and_index", "initial_value", "initial_value_and_index"] = (
        "observation"
    )
    commit: int = 1
    acceptance: Literal["and", "or"] = "and"
    value_clip: float | None = None

    def __post_init__(self) -> None:
        set_ = object.__setattr__  # frozen: normalise once, here
        relax = GeometricRelax() if self.relax is None else self.relax
        if not isinstance(relax, RelaxSchedule):
            raise TypeError(
                "relax must be a torchrl_multicalf.schedules.RelaxSchedule (e.g. GeometricRelax()); "
                f"got {type(relax).__name__}."
            )
        set_(self, "relax", relax)
        _check_nu(self.nu)
        set_(self, "nu", float(self.nu))
        _check_improvement(self.improvement)
        improvement = self.improvement
        comparator = self.comparator
        if comparator is not None:
            _check_comparator(comparator)
            if comparator in IMPROVEMENTS:
                if improvement != "relative" and improvement != comparator:
                    raise ValueError(
                        f"comparator={comparator!r} and improvement={improvement!r} disagree; give one of them."
                    )
                improvement = comparator  # type: ignore[assignment]
        set_(self, "improvement", improvement)
        set_(self, "comparator", improvement if comparator is None else comparator)
        if not isinstance(self.monotone_guard, bool):
            raise TypeError(f"monotone_guard must be a bool; got {self.monotone_guard!r}.")
        if self.generator is not None and not isinstance(self.generator, torch.Generator):
            raise TypeError(f"generator must be a torch.Generator or None; got {type(self.generator).__name__}.")
        if self.seed is not None and (isinstance(self.seed, bool) or not isinstance(self.seed, int)):
            raise TypeError(f"seed must be an int or None; got {self.seed!r}.")
        if self.seed is not None and self.generator is not None:
            raise ValueError("give seed (counter-based coins) or generator (drawn coins), not both.")
        _check_commit(self.commit)
        _check_acceptance(self.acceptance, self.comparator, self.value_clip)
        if self.value_clip is not None:
            set_(self, "value_clip", float(self.value_clip))
        if self.coin_key not in COIN_KEYS:
            raise ValueError(f"coin_key must be one of {COIN_KEYS}; got {self.coin_key!r}.")
        if self.coin_key != "observation" and self.seed is None:
            raise ValueError(f"coin_key={self.coin_key!r} keys the counter-based coins of seed=; give seed= too.")

    def __getstate__(self) -> dict[str, Any]:
        # a torch.Generator does not survive the pickling of multi-process collectors (spawned workers crashed
        # with "unable to resize file"): send its device and state, and rebuild it on arrival
        state = dict(self.__dict__)
        if self.generator is not None:
            state["generator"] = ("torch.Generator", str(self.generator.device), self.generator.get_state().tolist())
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        generator = state.get("generator")
        if isinstance(generator, tuple):
            _, device, rng_state = generator
            rebuilt = torch.Generator(device=device)
            rebuilt.set_state(torch.tensor(rng_state, dtype=torch.uint8))
            state = {**state, "generator": rebuilt}
        for name, value in state.items():
            object.__setattr__(self, name, value)

    @property
    def coins(self) -> str:
        """The source of the coins, ``"seed"``, ``"generator"`` or ``"global"`` (the global RNG)."""
        if self.seed is not None:
            return "seed"
        return "generator" if self.generator is not None else "global"

    def replace(self, **changes: Any) -> MultiCALFOptions:
        """A copy with ``changes`` applied (and checked)."""
        if "improvement" in changes and "comparator" not in changes and self.comparator in IMPROVEMENTS:
            changes["comparator"] = None  # the comparator followed the old improvement: follow the new one
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_mapping(cls, config: Mapping[str, Any]) -> MultiCALFOptions:
        r"""The options of a config block (e.g. the ``multicalf`` block of ``conf/evaluate.yaml``).

        Reads ``p_relax`` with ``decay`` (:math:`\lambda`) or ``budget`` (expected base actions per
        episode; it overrides ``decay``, :meth:`~torchrl_multicalf.schedules.GeometricRelax.for_total`), ``nu``,
        ``improvement``, ``monotone_guard``, ``comparator``, ``coin_key``, ``commit``, ``acceptance``, ``value_clip``
        and the coins: ``seed`` with
        ``coins`` = ``"seed"`` (counter-based, the default) or ``"generator"`` (a ``torch.Generator``
        seeded with it). Missing keys take the defaults; other keys are ignored (the block may hold
        script settings too).
        """
        get = config.get
        p_relax = get("p_relax", 0.8)
        budget = get("budget")
        if budget is not None:
            relax = GeometricRelax.for_total(budget, p_relax=p_relax)
        else:
            relax = GeometricRelax(p_relax=p_relax, decay=get("decay", 0.99))
        coins = get("coins", "seed")
        seed = get("seed")
        if coins not in ("seed", "generator"):
            raise ValueError(f"multicalf.coins must be 'seed' or 'generator'; got {coins!r}.")
        generator = None
        if coins == "generator" and seed is not None:
            generator, seed = torch.Generator().manual_seed(int(seed)), None
        return cls(
            relax=relax,
            nu=get("nu", 0.01),
            improvement=get("improvement", "relative"),
            monotone_guard=bool(get("monotone_guard", False)),
            comparator=get("comparator"),
            seed=None if seed is None else int(seed),
            generator=generator,
            coin_key=get("coin_key", "observation"),
            commit=int(get("commit", 1)),
            acceptance=get("acceptance", "and"),
            value_clip=get("value_clip"),
        )

    @classmethod
    def calf_wrapper(
        cls, *, nu: float, relax: RelaxSchedule, value_clip: float = 0.0, **fields: Any
    ) -> MultiCALFOptions:
        """The CALF wrapper's rule (aidagroup/calf-wrapper) as options: ``comparator="calf"``, ``acceptance="or"``.

        Examples:
            >>> options = MultiCALFOptions.calf_wrapper(nu=0.015502, relax=GeometricRelax(1.0, 0.950002), seed=0)
            >>> options.comparator, options.acceptance, options.value_clip
            ('calf', 'or', 0.0)
        """
        return cls(relax=relax, nu=nu, comparator="calf", acceptance="or", value_clip=value_clip, **fields)

    def __repr__(self) -> str:
        comparator = (
            self.comparator if isinstance(self.comparator, str) else getattr(self.comparator, "__name__", "callable")
        )
        coins = f"seed={self.seed}" if self.seed is not None else self.coins
        key = "" if self.coin_key == "observation" else f", coin_key={self.coin_key!r}"
        key += "" if self.commit == 1 else f", commit={self.commit}"
        key += "" if self.acceptance == "and" else f", acceptance={self.acceptance!r}"
        key += "" if self.value_clip is None else f", value_clip={self.value_clip}"
        return (
            f"MultiCALFOptions(relax={self.relax!r}, nu={self.nu}, improvement={self.improvement!r}, "
            f"comparator={comparator!r}, monotone_guard={self.monotone_guard}, coins={coins}{key})"
        )
