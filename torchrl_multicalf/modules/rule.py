"""The Multi-CALF rule as one component: options, input checks, coins, and the per-env state step."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torch import nn

from torchrl_multicalf.functional import clip_value, multicalf_step
from torchrl_multicalf.keys import select_diagnostics, state_keys, state_shape
from torchrl_multicalf.modules.branch import TensorDictBranch
from torchrl_multicalf.modules.options import MultiCALFOptions

__all__ = ["MultiCALFRule", "counter_coins", "episode_key"]

_MASK32 = 0xFFFFFFFF
_MIX = 0x45D9F3B  # < 2**27: products of 32-bit values stay below 2**59, so int64 never overflows


def _mix32(x: torch.Tensor) -> torch.Tensor:
    # a 32-bit integer finaliser (xor-shift-multiply), on int64 tensors holding values < 2**32
    x = ((x >> 16) ^ x) * _MIX & _MASK32
    x = ((x >> 16) ^ x) * _MIX & _MASK32
    return (x >> 16) ^ x


_GOLDEN = 0x9E3779B9  # a per-position offset: the same value at two positions hashes differently


def _int_bits(x: torch.Tensor) -> torch.Tensor:
    """The bits of each entry as int64 values in ``[0, 2**32)`` (64-bit entries folded), same shape."""
    if x.dtype in (torch.float64, torch.int64):
        bits = x.view(torch.int64) if x.dtype == torch.float64 else x
        return (bits ^ (bits >> 32)) & _MASK32
    if x.dtype == torch.float32:
        return x.view(torch.int32).to(torch.int64) & _MASK32
    if x.dtype in (torch.float16, torch.bfloat16):
        return x.view(torch.int16).to(torch.int64) & 0xFFFF
    return x.to(torch.int64) & _MASK32


def episode_key(observation: torch.Tensor) -> torch.Tensor:
    r"""A 32-bit hash of the bits of each observation: what the counter-based coins key an episode by.

    Every entry of the last dimension is mixed with its position, so two observations that differ in any
    bit (or are permutations of each other) get different keys except by a :math:`2^{-32}` chance;
    nothing depends on a network's arithmetic, the batch size or the batch order. An observation without
    a feature dimension (``[*batch]`` is not accepted) must be given as ``[*batch, 1]``.

    Args:
        observation (torch.Tensor): ``[*batch, obs_dim]`` (any dtype; floats are read bit for bit, so
            ``0.0`` and ``-0.0`` differ).

    Returns:
        ``[*batch, 1]`` int64 keys in :math:`[0, 2^{32})`.

    Examples:
        >>> obs = torch.tensor([[0.5, 1.0], [1.0, 0.5], [0.5, 1.0]])
        >>> k = episode_key(obs)
        >>> k.shape, k.dtype, bool(k[0] == k[2]), bool(k[0] != k[1])
        (torch.Size([3, 1]), torch.int64, True, True)
        >>> bool((episode_key(obs[:1]) == k[:1]).all())   # batch 1 or batch 3: the same key
        True
    """
    if observation.dim() < 1:
        raise ValueError(f"observation must be [*batch, obs_dim]; got a tensor of shape {list(observation.shape)}.")
    bits = _int_bits(observation)
    position = torch.arange(observation.shape[-1], device=observation.device, dtype=torch.int64)
    mixed = _mix32((bits + position * _GOLDEN) & _MASK32)
    return _mix32(mixed.sum(-1, keepdim=True) & _MASK32)


def counter_coins(
    seed: int,
    episode_key: torch.Tensor,
    step: torch.Tensor,
    *,
    stream: torch.Tensor | None = None,
    dtype=torch.float32,
) -> torch.Tensor:
    r"""Coins :math:`U_t \in [0, 1)` computed from ``(seed, episode_key, step)``, not drawn from an RNG.

    A counter-based generator: the same seed, episode and step give the same coin in any process,
    batch position or collector layout, and nothing has to be shared between workers. Multi-CALF
    keys an episode by :func:`episode_key` of its first observation (its ``episode_key`` state,
    ``coin_key="observation"``), or, as before 2026-12, by the float32 bits of :math:`V_b(S_0)`
    (``coin_key="initial_value"``).

    Args:
        seed (int): any integer (its low 32 bits are used).
        episode_key (torch.Tensor): the episode's identity, shape ``[..., 1]``: int64 keys (their low 32
            bits, e.g. :func:`episode_key`) or float values (their float32 bits).
        step (torch.Tensor): int64 step index in the episode, same shape.

    Keyword Args:
        stream (torch.Tensor, optional): int64 stream index mixed into the key (e.g. each env's position in
            the batch, ``coin_key="observation_and_index"``), same shape. Defaults to ``None``.
        dtype (torch.dtype): output dtype. Defaults to ``torch.float32``.

    Examples:
        >>> key, t = torch.tensor([[0.5], [0.5], [2.0]]), torch.tensor([[0], [0], [0]])
        >>> u = counter_coins(7, key, t)
        >>> bool(u[0] == u[1]), bool(u[0] != u[2]), bool(((u >= 0) & (u < 1)).all())
        (True, True, True)
        >>> bool((counter_coins(7, key, t) == u).all()), bool((counter_coins(8, key, t) != u).all())
        (True, True)
        >>> v = counter_coins(7, key, t, stream=torch.tensor([[0], [1], [2]]))
        >>> bool(v[0] != v[1])  # the same state, another stream: another coin
        True
    """
    step = step if step.dtype == torch.int64 else step.to(torch.int64)
    if episode_key.dtype == torch.int64:
        bits = episode_key & _MASK32
    else:
        key = episode_key if episode_key.dtype == torch.float32 else episode_key.to(torch.float32)
        bits = key.view(torch.int32).to(torch.int64)
    # one linear mix of the three counters, then one finaliser. Only the sum's low 32 bits are kept, and they
    # depend only on the low 32 bits of each term (two's complement), so the key's sign-extended bits need no
    # mask first (|bits * _MIX| < 2**58, the step term < 2**62: the sum never overflows int64)
    h = torch.add((step & _MASK32) * 0x2C1B3C6D, bits, alpha=_MIX).add_((int(seed) * 0x297A2D39) & _MASK32)
    h = h & _MASK32
    if stream is not None:  # a second round keyed by the stream, so stream 0 differs from no stream
        h = _mix32(h).add_((stream.to(torch.int64) & _MASK32) * 0x1B873593 + 0x3C6EF372) & _MASK32
    h = _mix32(h) >> 8  # 24 bits: exact in float32, so scaling by 2**-24 there is exact too
    if dtype in (torch.float32, torch.float64):
        return h.to(dtype) * 2.0**-24
    return (h.to(torch.float64) * 2.0**-24).to(dtype)


def _seeded_coins(
    seed: int,
    dtype: torch.dtype,
    stream: torch.Tensor | None,
    key: torch.Tensor | None,
    step: torch.Tensor,
    value_base_init: torch.Tensor,
) -> torch.Tensor:
    # ``key``: the episode key (coins keyed by the observation); ``None``: the clipped V_b(S_0) multicalf_step passes
    return counter_coins(seed, value_base_init if key is None else key, step, stream=stream, dtype=dtype)


def _batch_index(like: torch.Tensor) -> torch.Tensor:
    """Each env's flat position in the batch, shape of ``like`` (``[*batch, 1]``)."""
    return torch.arange(like.numel(), device=like.device).reshape(like.shape)


def _shape(t: torch.Tensor) -> list[int]:
    return list(t.shape)


class MultiCALFRule(nn.Module):
    r"""Algorithm 1 of the paper as one component: its options, input checks, coins and state update.

    :class:`~torchrl_multicalf.MultiCALFModule` (policy side) and
    :class:`~torchrl_multicalf.MultiCALFTransform` (env side) each own one; neither re-implements
    any of it. Given both branches' actions and values, the ``InitTracker`` flag and the per-env
    state (:data:`~torchrl_multicalf.keys.STATE_KEYS`), :meth:`forward` returns the executed action,
    the per-step diagnostics and the next state (see
    :func:`~torchrl_multicalf.functional.multicalf_step`).

    Args:
        options (MultiCALFOptions, optional): the rule's options, held (not copied): export and the
            module/transform pairs share one object. Defaults to ``None``: built from ``**option_fields``.

    Keyword Args:
        num_bases (int): the number of base candidates K. Defaults to ``1``.
        diagnostics (sequence of str, optional): which of
            :data:`~torchrl_multicalf.keys.DIAGNOSTIC_KEYS` to write. Defaults to all of them.
        owner (str): the name used in error messages. Defaults to ``"MultiCALFRule"``.
        **option_fields: the fields of :class:`~torchrl_multicalf.modules.options.MultiCALFOptions`
            (``relax``, ``nu``, ``improvement``, ``monotone_guard``, ``comparator``, ``seed``,
            ``generator``, ``coin_key``, ``commit``, ``acceptance``, ``value_clip``), when ``options`` is not given.

    Examples:
        >>> from torchrl_multicalf import GeometricRelax
        >>> rule = MultiCALFRule(relax=GeometricRelax(1.0, 0.5), seed=0, diagnostics=("use_base",))
        >>> state = rule.zero_state(torch.Size([2]))
        >>> action, diag, nxt = rule(
        ...     torch.ones(2, 1), -torch.ones(2, 1), torch.ones(2, 1), torch.zeros(2, 1),
        ...     torch.ones(2, 1, dtype=torch.bool), state, observation=torch.tensor([[0.1], [0.2]]))
        >>> sorted(diag), nxt["step"].flatten().tolist()
        (['use_base'], [1, 1])
        >>> MultiCALFRule(rule.options, num_bases=2).options is rule.options
        True
    """

    def __init__(
        self,
        options: MultiCALFOptions | None = None,
        *,
        num_bases: int = 1,
        diagnostics: Sequence[str] | None = None,
        owner: str = "MultiCALFRule",
        **option_fields: Any,
    ) -> None:
        super().__init__()
        if options is None:
            options = MultiCALFOptions(**option_fields)
        elif not isinstance(options, MultiCALFOptions):
            raise TypeError(f"options must be a MultiCALFOptions or None; got {type(options).__name__}.")
        elif option_fields:
            raise ValueError(
                f"{owner}: give options= or the individual options ({sorted(option_fields)}), not both; "
                "options.replace(...) makes a changed copy."
            )
        if isinstance(num_bases, bool) or not isinstance(num_bases, int) or num_bases < 1:
            raise ValueError(f"num_bases must be an int >= 1 (the number of base candidates); got {num_bases!r}.")
        self.options = options
        self.num_bases = num_bases
        self.diagnostics: tuple[str, ...] = select_diagnostics(diagnostics)
        self.owner = owner

    # the options, readable on the rule (and on the module and transform that hold it)
    relax = property(lambda self: self.options.relax)
    nu = property(lambda self: self.options.nu)
    improvement = property(lambda self: self.options.improvement)
    monotone_guard = property(lambda self: self.options.monotone_guard)
    comparator = property(lambda self: self.options.comparator)
    seed = property(lambda self: self.options.seed)
    generator = property(lambda self: self.options.generator)

    @property
    def state_keys(self) -> tuple[str, ...]:
        """This rule's per-env state entries (:func:`~torchrl_multicalf.keys.state_keys` of its ``commit``)."""
        return state_keys(self.options.commit)

    # ------------------------------------------------------------------ checks
    def check_inputs(
        self,
        batch_shape: torch.Size,
        action_base: torch.Tensor,
        action_alt: torch.Tensor,
        value_base: torch.Tensor,
        value_alt: torch.Tensor,
        *,
        names: dict[str, str],
    ) -> None:
        """Raises ``ValueError`` unless the values are ``[*batch, 1]`` and both actions one ``[*batch, ...]`` shape.

        ``names`` maps ``"base_value"``, ``"alt_value"``, ``"base_actor"``, ``"alt_actor"`` to the
        descriptions used in the message (module type and key).
        """
        expected = [*batch_shape, 1]
        for value, name in ((value_base, "base_value"), (value_alt, "alt_value")):
            if _shape(value) != expected:
                raise ValueError(
                    f"{self.owner}: {names[name]} gave a value of shape {_shape(value)}; expected "
                    f"{expected} ([*batch, 1], one value per env). A squeezed [*batch] value or a "
                    "[*batch, k] output would compare one env against others: make the critic keep "
                    "its trailing dimension of size 1."
                )
        if action_base.shape != action_alt.shape:
            raise ValueError(
                f"{self.owner}: the actions must have one shape; {names['base_actor']} gave "
                f"{_shape(action_base)} and {names['alt_actor']} gave {_shape(action_alt)}."
            )
        if list(action_base.shape[: len(batch_shape)]) != list(batch_shape) or action_base.dim() == len(batch_shape):
            raise ValueError(
                f"{self.owner}: the actions must have shape [*batch, *action_shape] with batch "
                f"{list(batch_shape)}; got {_shape(action_base)}."
            )

    # ------------------------------------------------------------------ state
    @property
    def needs_value_at_alt(self) -> bool:
        """Whether :meth:`forward` needs ``value_base_at_alt`` (the ``"same_critic"`` comparator)."""
        return self.comparator == "same_critic"

    def critic_branches(
        self, critics: Sequence[TensorDictModuleBase], action_key, names: Sequence[str]
    ) -> list[TensorDictBranch]:
        """The base critics as branches that score another action (for ``"same_critic"``; else ``[]``).

        Raises ``ValueError`` naming the critic (``names[k]``) when one does not read ``action_key``.
        """
        if not self.needs_value_at_alt:
            return []
        for critic, name in zip(critics, names, strict=True):
            if action_key not in [unravel_key(key) for key in critic.in_keys]:
                raise ValueError(
                    f"comparator='same_critic' scores both actions with the base critic, so {name} must read the "
                    f"action {action_key!r} (a Q-function such as TwinQValue); it reads {list(critic.in_keys)}."
                )
        return [
            TensorDictBranch(f"{name}_at_alt", critic, action_key=action_key, extra_inputs=[action_key])
            for critic, name in zip(critics, names, strict=True)
        ]

    def stack_candidates(
        self,
        batch_shape: torch.Size,
        proposals: Sequence[tuple[torch.Tensor, torch.Tensor]],
        action_alt: torch.Tensor,
        value_alt: torch.Tensor,
        *,
        names: Sequence[dict[str, str]],
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Checks each candidate's ``(action, value)`` (:meth:`check_inputs`) and stacks them.

        Returns ``(action_base, value_base)``: the candidate's own tensors for one candidate, else
        ``[*batch, K, *action]`` and ``[*batch, K]``.
        """
        for (action, value), name in zip(proposals, names, strict=True):
            self.check_inputs(batch_shape, action, action_alt, value, value_alt, names=name)
        if len(proposals) == 1:
            return proposals[0]
        return torch.stack([a for a, _ in proposals], len(batch_shape)), torch.cat([v for _, v in proposals], -1)

    @staticmethod
    def values_at(branches: Sequence[TensorDictBranch], tensordict: TensorDictBase, action: torch.Tensor):
        """Each critic branch of :meth:`critic_branches` at ``action``: ``[*batch, 1]`` for one, ``[*batch, K]``."""
        values = [branch.value_at(tensordict, action) for branch in branches]
        return values[0] if len(values) == 1 else torch.cat(values, -1)

    def goal_flag(self, tensordict: TensorDictBase, goal_key: NestedKey | None, like: torch.Tensor):
        """The goal lock's flag read from ``goal_key`` (``None`` without a lock), checked to be bool and shaped as
        ``like`` (``is_init``, ``[*batch, 1]``): ``ValueError`` naming ``goal_key`` otherwise."""
        if goal_key is None:
            return None
        in_goal = tensordict.get(goal_key, None)
        if in_goal is None or in_goal.dtype != torch.bool or in_goal.shape != like.shape:
            found = "nothing" if in_goal is None else f"{in_goal.dtype} of shape {list(in_goal.shape)}"
            raise ValueError(
                f"{self.owner}: goal_key={goal_key!r} must hold a bool [*batch, 1] flag (set where the state is "
                f"inside the goal set: the alternative acts there); found {found}."
            )
        return in_goal

    def zero_state(self, batch_shape: torch.Size, device=None, dtype=torch.float32) -> TensorDict:
        """The per-env state at zero (what the primer writes at reset): ``[*batch, K]`` or ``[*batch, 1]`` each."""
        return TensorDict(
            {
                name: torch.zeros(
                    (*batch_shape, *state_shape(name, self.num_bases)),
                    dtype=dtype if name in ("v_dagger_base", "v_dagger_alt", "value_base_init") else torch.int64,
                    device=device,
                )
                for name in self.state_keys
            },
            batch_size=batch_shape,
            device=device,
        )

    @property
    def keys_by_observation(self) -> bool:
        """Whether the counter-based coins key an episode by its first observation (``seed`` with
        ``coin_key="observation"`` or ``"observation_and_index"``)."""
        return self.options.seed is not None and self.options.coin_key.startswith("observation")

    def next_episode_key(
        self, is_init: torch.Tensor, state: TensorDictBase, observation: torch.Tensor | None
    ) -> torch.Tensor:
        """The episode's key after this step's reset: :func:`episode_key` of ``observation`` where ``is_init`` is set
        (coins keyed by the observation), else the state's ``episode_key`` carried on."""
        carried = state.get("episode_key")
        if not self.keys_by_observation:
            return carried
        # eager on the CPU, a step where no episode starts keeps its key without hashing (the hash is the costlier
        # part of the rule's step: 1.2-1.6x the rule's time at batch 1 and 64); compiled or on an accelerator the
        # key is computed and selected, with no branch and no host sync
        if not torch.compiler.is_compiling() and is_init.device.type == "cpu" and not bool(is_init.any()):
            return carried
        if observation is None:
            raise ValueError(
                f"{self.owner}: coin_key={self.options.coin_key!r} keys the coins of seed= by the episode's first "
                "observation, but no observation was given (pass observation=, the tensor the policy reads)."
            )
        if observation.shape[: is_init.dim() - 1] != is_init.shape[:-1]:
            raise ValueError(
                f"{self.owner}: the observation that keys the coins has shape {list(observation.shape)}; expected "
                f"[*batch, obs_dim] with batch {list(is_init.shape[:-1])}."
            )
        return torch.where(is_init, episode_key(observation.reshape(*is_init.shape[:-1], -1)), carried)

    def coins(
        self,
        is_init: torch.Tensor,
        state: TensorDictBase,
        value_base: torch.Tensor,
        observation: torch.Tensor | None = None,
    ) -> torch.Tensor:
        """This step's coins :math:`U_t`, shape of ``is_init``: exactly those :meth:`forward` draws.

        ``observation`` (``[*batch, obs_dim]``) is needed for coins keyed by the observation (the default
        with ``seed``); with ``coin_key="initial_value"`` the key is the base's value as the rule compares it
        (clipped at ``value_clip``).
        """
        options = self.options
        if options.seed is not None:
            step = torch.where(is_init, 0, state.get("step"))
            if self.keys_by_observation:
                key = self.next_episode_key(is_init, state, observation)
            else:
                value = clip_value(value_base[..., :1], options.value_clip)
                key = torch.where(is_init, value, state.get("value_base_init")[..., :1])
            return counter_coins(options.seed, key, step, stream=self._stream(is_init), dtype=value_base.dtype)
        if options.generator is not None:
            if torch.compiler.is_compiling():
                raise RuntimeError(
                    f"{self.owner}: coins from a torch.Generator (generator=) cannot be compiled (Dynamo cannot "
                    "trace a Generator argument); use seed= (counter-based coins, the same decisions compiled or "
                    "not) or the global RNG."
                )
            generator = options.generator
            return torch.rand(is_init.shape, generator=generator, device=value_base.device, dtype=value_base.dtype)
        # rand_like, not rand(shape): a symbolic batch size (a second batch shape under torch.compile) traces
        return torch.rand_like(value_base[..., :1])

    def _stream(self, like: torch.Tensor) -> torch.Tensor | None:
        return _batch_index(like) if self.options.coin_key.endswith("_and_index") else None

    def forward(
        self,
        action_base: torch.Tensor,
        action_alt: torch.Tensor,
        value_base: torch.Tensor,
        value_alt: torch.Tensor,
        is_init: torch.Tensor,
        state: TensorDictBase,
        uniform: torch.Tensor | None = None,
        value_base_at_alt: torch.Tensor | None = None,
        in_goal: torch.Tensor | None = None,
        observation: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor], TensorDict]:
        """One step for a batch of envs: ``(action, diagnostics, next_state)``.

        ``state`` holds :attr:`state_keys`; ``uniform`` (the coins) is
        drawn by :meth:`coins` when not given. ``observation`` (``[*batch, obs_dim]``) keys the episode for
        counter-based coins keyed by the observation (needed then unless ``uniform`` is given; without it
        the state's ``episode_key`` is carried on). ``diagnostics`` has the names chosen at construction.
        With K candidates, ``value_base`` is ``[*batch, K]`` and ``action_base`` ``[*batch, K, *action]``;
        ``value_base_at_alt`` (same shape as ``value_base``) is needed by the ``"same_critic"`` comparator.
        """
        options = self.options
        self._check_dtypes(value_base, value_alt, state)
        coins: torch.Tensor | Callable[[torch.Tensor, torch.Tensor], torch.Tensor]
        if uniform is not None and observation is None:
            next_key = state.get("episode_key")
        else:
            next_key = self.next_episode_key(is_init, state, observation)
        if uniform is not None:
            coins = uniform
        elif options.seed is not None:
            # keyed by the step counter multicalf_step resets (so the reset is not computed twice) and by the
            # episode key, or with coin_key="initial_value" by the clipped V_b(S_0) it resets
            key = next_key if self.keys_by_observation else None
            coins = functools.partial(_seeded_coins, options.seed, value_base.dtype, self._stream(is_init), key)
        else:
            coins = self.coins(is_init, state, value_base)
        out = multicalf_step(
            action_base=action_base,
            action_alt=action_alt,
            value_base=value_base,
            value_alt=value_alt,
            is_init=is_init,
            step=state.get("step"),
            base_count=state.get("base_count"),
            v_dagger_base=state.get("v_dagger_base"),
            v_dagger_alt=state.get("v_dagger_alt"),
            value_base_init=state.get("value_base_init"),
            rho_fn=options.relax,
            uniform=coins,
            nu=options.nu,
            improvement=options.improvement,
            monotone_guard=options.monotone_guard,
            validate=False,
            comparator=options.comparator,
            value_base_at_alt=value_base_at_alt,
            commit=options.commit,
            commit_left=state.get("commit_left", None),
            commit_choice=state.get("commit_choice", None),
            acceptance=options.acceptance,
            value_clip=options.value_clip,
            in_goal=in_goal,
        )
        available = {
            "use_base": out.use_base,
            "choice": out.choice,
            "rho": out.rho,
            "value_base": out.value_base,
            "value_alt": value_alt,
            "uniform": out.uniform,
            "nonfinite": out.nonfinite,
            "action_base": action_base,
            "action_alt": action_alt,
        }
        diagnostics = {name: available[name] for name in self.diagnostics}
        next_state = TensorDict(
            {
                "v_dagger_base": out.next_v_dagger_base,
                "v_dagger_alt": out.next_v_dagger_alt,
                "step": out.next_step,
                "base_count": out.next_base_count,
                "value_base_init": out.value_base_init,
                "episode_key": next_key,
                **(
                    {"commit_left": out.next_commit_left, "commit_choice": out.next_commit_choice}
                    if options.commit > 1
                    else {}
                ),
            },
            batch_size=state.batch_size,
            device=state.device,
        )
        return out.action, diagnostics, next_state

    def _check_dtypes(self, value_base: torch.Tensor, value_alt: torch.Tensor, state: TensorDictBase) -> None:
        v_dagger = state.get("v_dagger_base")
        if value_base.dtype != value_alt.dtype or value_base.dtype != v_dagger.dtype:
            fix = (
                f"build the transform for their dtype: MultiCALFTransform(..., dtype={value_base.dtype})"
                if self.owner == "MultiCALFTransform"
                else f"build the primer for their dtype: policy.make_tensordict_primer(dtype={value_base.dtype})"
            )
            raise TypeError(
                f"{self.owner}: the critics' values are {value_base.dtype} (base) and {value_alt.dtype} "
                f"(alternative) and the state is {v_dagger.dtype}; they must be one dtype (the state would "
                f"otherwise be written in another dtype than its specs). Cast the critics, or {fix}."
            )

    def extra_repr(self) -> str:
        return f"{self.options!r}, num_bases={self.num_bases}"
