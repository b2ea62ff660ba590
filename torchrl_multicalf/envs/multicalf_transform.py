"""Multi-CALF on the env side: a transform that overrides a base policy's proposals."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_multicalf.functional import Comparator
from torchrl_multicalf.keys import STATE_KEYS, state_specs
from torchrl_multicalf.modules.branch import TensorDictBranch, check_module
from torchrl_multicalf.modules.rule import MultiCALFRule
from torchrl_multicalf.schedules import RelaxSchedule

__all__ = ["MultiCALFTransform"]

_STASH = "_multicalf_next"
_ACTION_DIAGNOSTICS = ("action_base", "action_alt")


class MultiCALFTransform(TensorDictPrimer):
    r"""Applies Multi-CALF's switching rule to the actions a base policy sends to the env.

    The collector's policy is the base actor :math:`\pi_b`; its action is the *proposal*. Before
    each env step this transform runs the alternative actor :math:`\pi_a`, evaluates both
    critics (the base critic on the proposal, so a Q-critic gives :math:`Q(s, a_b)`) and
    executes the proposal or the alternative's action by Algorithm 1 of the paper, exactly as
    :class:`~torchrl_multicalf.MultiCALFModule` does (both call
    :func:`~torchrl_multicalf.functional.multicalf_step`).

    **What is recorded.** Off-policy learners must learn from what was executed. The transform
    therefore overwrites the caller's root ``action_key`` tensor *in place* with the executed
    action, so rollouts, collector batches and replay buffers hold the executed action under
    ``"action"`` (and ``TD3Loss`` trains on it unchanged); the proposal is kept under
    ``("next", state_key, "action_base")``. This departs from TorchRL's usual inverse transforms,
    which leave the policy's action untouched, on purpose; the policy's action tensor must
    therefore be writable (a fresh tensor each step, as every TorchRL actor returns).

    The per-step diagnostics of :class:`~torchrl_multicalf.MultiCALFModule` (``use_base``, ``rho``,
    ``value_base``, ``value_alt``, ``uniform``, ``nonfinite``, ``action_base``, ``action_alt``) and
    the next state (``v_dagger_base``, ``v_dagger_alt``, ``step``, ``base_count``,
    ``value_base_init``) are written as fresh tensors to ``("next", state_key, ...)``, like any
    observation an env step produces: the decision taken at step ``t`` is in step ``t``'s
    ``"next"`` entry, and, after :func:`~torchrl.envs.utils.step_mdp`, at the root of step ``t + 1``
    (zeros at the root of an episode's first step). The transform is a
    :class:`~torchrl.envs.TensorDictPrimer` for these entries, so they are registered in the specs
    and reset per env by the primer's own reset.

    **Placement.** The transform must wrap the batched env, not sit inside the workers of a
    :class:`~torchrl.envs.ParallelEnv`: a worker cannot change the caller's action, so the record
    would differ from what was executed. It detects that placement (the action arrives in shared
    memory) and raises with the fix: ``TransformedEnv(ParallelEnv(n, make_env), Compose(InitTracker(),
    MultiCALFTransform(...)))``. An :class:`~torchrl.envs.InitTracker` must be in the same env.

    **How this differs from** :class:`~torchrl.envs.ConditionalPolicySwitch`. That transform
    checks a deterministic condition on the *next* observation and, while it holds, plays extra
    env steps with another policy (turn-taking, e.g. an opponent's move), leaving the main
    policy's action as it was. Multi-CALF instead decides *before* the step which of two
    actions is executed, stochastically (:math:`\rho_t`), with per-env state
    (:math:`v^\dagger`, the step counter) that resets with the episode, and records the
    executed action.

    Args:
        alt_actor (TensorDictModuleBase): the alternative policy :math:`\pi_a`, writing ``action_key``.
        base_value (TensorDictModuleBase): the base critic (one out_key), evaluated on the
            proposal (its in_keys may include ``action_key``).
        alt_value (TensorDictModuleBase): the alternative critic (one out_key), evaluated on
            the alternative's action.

    Keyword Args:
        relax (RelaxSchedule): :math:`\rho_t`. Defaults to ``GeometricRelax(0.8, 0.99)``.
        nu (float): threshold for updating :math:`v^\dagger`. Defaults to ``0.01``.
        improvement (str): ``"relative"`` or ``"paper"``. Defaults to ``"relative"``.
        monotone_guard (bool): Theorem 2's condition (see ``MultiCALFModule``). Defaults to ``False``.
        comparator (str or callable, optional): when a base candidate beats the alternative (see
            :class:`~torchrl_multicalf.MultiCALFModule`); ``"same_critic"`` evaluates ``base_value`` on the
            alternative's action too. Defaults to ``None``: ``improvement``.
        more_bases (sequence): ``(actor, value)`` pairs, the base candidates 1..K-1 besides the proposal
            (candidate 0), each an actor and its critic, as in
            :meth:`~torchrl_multicalf.MultiCALFModule.from_policies`. Defaults to ``()``.
        seed (int, optional): counter-based coins (see :class:`~torchrl_multicalf.MultiCALFModule`).
            Defaults to ``None``.
        generator (torch.Generator, optional): source of the coins (single process only).
            Defaults to ``None``.
        action_key (NestedKey): the action entry. Defaults to ``"action"``.
        is_init_key (NestedKey): the ``InitTracker`` flag. Defaults to ``"is_init"``.
        state_key (NestedKey): where state and diagnostics live. Defaults to ``"multicalf"``.
        diagnostics (sequence of str, optional): which diagnostics to write. Defaults to all.

    Examples:
        >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
        >>> from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv
        >>> safety = MultiCALFTransform(
        ...     ConstantActor([-1.0]),
        ...     LinearValue([0.0, 0.0, 0.0], in_keys=["action", "observation"]),  # base never improves
        ...     LinearValue([1.0, 0.0]),                                         # alternative improves
        ... )
        >>> env = TransformedEnv(MockEnv([3, 4]), Compose(InitTracker(), safety))
        >>> ro = env.rollout(4, ConstantActor([1.0]), break_when_any_done=False)
        >>> ro["action"].squeeze(-1).tolist()                    # executed
        [[-1.0, -1.0, -1.0, -1.0], [-1.0, -1.0, -1.0, -1.0]]
        >>> ro["next", "multicalf", "action_base"].squeeze(-1).tolist()  # proposed
        [[1.0, 1.0, 1.0, 1.0], [1.0, 1.0, 1.0, 1.0]]
        >>> ro["next", "multicalf", "step"].squeeze(-1).tolist()
        [[1, 2, 3, 1], [1, 2, 3, 4]]
    """

    def __init__(
        self,
        alt_actor: TensorDictModuleBase,
        base_value: TensorDictModuleBase,
        alt_value: TensorDictModuleBase,
        *,
        relax: RelaxSchedule | None = None,
        nu: float = 0.01,
        improvement: Literal["relative", "paper"] = "relative",
        monotone_guard: bool = False,
        comparator: str | Comparator | None = None,
        more_bases: Sequence[tuple[TensorDictModuleBase, TensorDictModuleBase]] = (),
        seed: int | None = None,
        generator: torch.Generator | None = None,
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        state_key: NestedKey = "multicalf",
        diagnostics: Sequence[str] | None = None,
    ) -> None:
        for module, name in (
            (alt_actor, "alt_actor"),
            (base_value, "base_value"),
            (alt_value, "alt_value"),
        ):
            check_module(module, name)
        more_bases = list(more_bases)
        for k, pair in enumerate(more_bases, start=1):
            if not isinstance(pair, (tuple, list)) or len(pair) != 2:
                raise ValueError(f"more_bases must hold (actor, value) pairs; entry {k - 1} is {pair!r}.")
            check_module(pair[0], f"more_bases[{k - 1}] actor")
            check_module(pair[1], f"more_bases[{k - 1}] value")
        num_bases = 1 + len(more_bases)
        rule = MultiCALFRule(
            relax=relax,
            nu=nu,
            improvement=improvement,
            monotone_guard=monotone_guard,
            comparator=comparator,
            num_bases=num_bases,
            seed=seed,
            generator=generator,
            diagnostics=diagnostics,
            owner="MultiCALFTransform",
        )
        specs = dict(state_specs(num_bases=num_bases))
        scalar_dtype = {"use_base": torch.bool, "nonfinite": torch.bool, "choice": torch.int64}
        for name in rule.diagnostics:
            if name not in _ACTION_DIAGNOSTICS:
                shape = (num_bases,) if name == "value_base" else (1,)
                specs[name] = Unbounded(shape=shape, dtype=scalar_dtype.get(name, torch.float32))
        super().__init__(Composite({state_key: Composite(specs)}), default_value=0, expand_specs=True)
        self.rule = rule
        self.alt_actor = alt_actor
        self.base_value = base_value
        self.alt_value = alt_value
        self.action_key = unravel_key(action_key)
        self.is_init_key = unravel_key(is_init_key)
        self.state_key = state_key
        self._prefix = state_key if isinstance(state_key, tuple) else (state_key,)
        self.more_bases = torch.nn.ModuleList([torch.nn.ModuleList(pair) for pair in more_bases])
        self._base = TensorDictBranch("base", base_value, action_key=action_key, extra_inputs=[action_key])
        self._more = [
            TensorDictBranch(f"base{k}", actor, value, action_key=action_key)
            for k, (actor, value) in enumerate(more_bases, start=1)
        ]
        self._alt = TensorDictBranch("alt", alt_actor, alt_value, action_key=action_key)
        self._names = {**self._base.describe(), **self._alt.describe(), "base_actor": "the policy (base proposal)"}
        self._more_names = [{**b.describe("base"), **self._alt.describe()} for b in self._more]
        critics = [base_value, *(value for _, value in more_bases)]
        names = ["base_value", *(f"more_bases[{k}] value" for k in range(len(more_bases)))]
        self._at_alt = rule.critic_branches(critics, self.action_key, names)

    relax = property(lambda self: self.rule.relax)
    nu = property(lambda self: self.rule.nu)
    improvement = property(lambda self: self.rule.improvement)
    monotone_guard = property(lambda self: self.rule.monotone_guard)

    # ------------------------------------------------------------------ specs
    def _require_parent(self):
        parent = self.parent
        if parent is None:
            raise RuntimeError(
                "MultiCALFTransform needs a parent env: use it inside a TransformedEnv "
                "(e.g. env.append_transform(Compose(InitTracker(), MultiCALFTransform(...)))), "
                "not in a replay buffer or on its own."
            )
        return parent

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        # the action diagnostics take the action's shape, known once the transform has a parent
        parent = self._require_parent()
        state = self.primers[self.state_key]
        action = parent.full_action_spec_unbatched[self.action_key]
        for name in _ACTION_DIAGNOSTICS:
            if name in self.rule.diagnostics and name not in state.keys():
                candidates = (self.rule.num_bases,) if name == "action_base" and self.rule.num_bases > 1 else ()
                state[name] = Unbounded(
                    shape=(*state.shape, *candidates, *action.shape), dtype=action.dtype, device=state.device
                )
                self.default_value[(*self._prefix, name)] = 0
        return super().transform_observation_spec(observation_spec)

    # ------------------------------------------------------------------ the rule
    def _inv_call(self, tensordict: TensorDictBase) -> TensorDictBase:
        self._require_parent()
        is_init = tensordict.get(self.is_init_key, None)
        state = tensordict.get(self.state_key, None)
        proposal = tensordict.get(self.action_key, None)
        if is_init is None or state is None or proposal is None:
            missing = [
                k
                for k, v in (
                    (self.is_init_key, is_init),
                    (self.state_key, state),
                    (self.action_key, proposal),
                )
                if v is None
            ]
            raise KeyError(
                f"MultiCALFTransform: {missing} not found in the tensordict sent to env.step. The env "
                "needs an InitTracker (Compose(InitTracker(), MultiCALFTransform(...))) and must have "
                "been reset, and the policy must write the action."
            )
        if proposal.is_shared() and proposal.device.type == "cpu":
            raise RuntimeError(
                "MultiCALFTransform received the action in shared memory: it is most likely inside the "
                "workers of a ParallelEnv, where it cannot record the executed action in the caller's "
                "tensordict (the record would differ from what the env executed). Put it around the "
                "batched env instead: TransformedEnv(ParallelEnv(n, make_env), Compose(InitTracker(), "
                "MultiCALFTransform(...)))."
            )
        with torch.no_grad():
            _, value_base = self._base(tensordict)
            more = [branch(tensordict) for branch in self._more]
            action_alt, value_alt = self._alt(tensordict)
            action_base, value_base = self.rule.stack_candidates(
                is_init.shape[:-1],
                [(proposal.clone(), value_base), *more],
                action_alt,
                value_alt,
                names=[self._names, *self._more_names],
            )
            value_at_alt = self.rule.values_at(self._at_alt, tensordict, action_alt) if self._at_alt else None
            action, diagnostics, next_state = self.rule(
                action_base, action_alt, value_base, value_alt, is_init, state, value_base_at_alt=value_at_alt
            )
            try:
                proposal.copy_(action)
            except RuntimeError as err:
                raise RuntimeError(
                    "MultiCALFTransform records the executed action by overwriting the policy's "
                    f"{self.action_key!r} tensor in place, and that failed ({err}). Make the policy "
                    "return a fresh, writable tensor (e.g. .clone() an expanded constant)."
                ) from err
        for name, value in diagnostics.items():
            next_state.set(name, value)
        tensordict.set(_STASH, next_state)
        return tensordict

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        stash = tensordict.get(_STASH, None)
        if stash is None:
            raise RuntimeError(
                "MultiCALFTransform._step ran without its inverse pass; call env.step on the "
                "TransformedEnv that holds this transform."
            )
        next_tensordict.set(self.state_key, stash)
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        return tensordict

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.rule.extra_repr()}, state_key={self.state_key!r})"


assert "use_base" not in STATE_KEYS
