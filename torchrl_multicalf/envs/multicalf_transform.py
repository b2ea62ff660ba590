"""Multi-CALF on the env side: a transform that overrides a base policy's proposals."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.data import Composite, Unbounded
from torchrl.envs import TensorDictPrimer

from torchrl_multicalf.keys import STATE_KEYS, select_diagnostics, state_specs
from torchrl_multicalf.modules.branch import TensorDictBranch, check_module
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.modules.rule import MultiCALFRule

__all__ = ["STALE_KEYS", "MultiCALFTransform"]

_ACTION_DIAGNOSTICS = ("action_base", "action_alt")
#: What a ``ProbabilisticActor`` writes about its own action (TorchRL's default key names).
STALE_KEYS: tuple[str, ...] = ("action_log_prob", "sample_log_prob", "loc", "scale")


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
        options (MultiCALFOptions, optional): the rule's options (see
            :class:`~torchrl_multicalf.modules.options.MultiCALFOptions`), held by the transform's rule.
            Defaults to ``None``: built from ``**option_fields``. ``comparator="same_critic"`` evaluates
            ``base_value`` on the alternative's action too.
        more_bases (sequence): ``(actor, value)`` pairs, the base candidates 1..K-1 besides the proposal
            (candidate 0), each an actor and its critic, as in
            :meth:`~torchrl_multicalf.MultiCALFModule.from_policies`. Defaults to ``()``.
        stale_keys (sequence of NestedKey): entries the policy wrote about *its* action (a
            ``ProbabilisticActor``'s log-probability and distribution parameters). Where the executed
            action is not the proposal, each present one is set to NaN, so that no on-policy loss (PPO)
            reads the log-probability of an action that was not executed without noticing; where the
            proposal was executed they are untouched. Defaults to ``("action_log_prob", "sample_log_prob",
            "loc", "scale")``. For PPO under a guard prefer :class:`~torchrl_multicalf.MultiCALFModule`
            (the combined policy is the policy), or weight the loss with ``("next", state_key, "use_base")``.
        action_key (NestedKey): the action entry. Defaults to ``"action"``.
        is_init_key (NestedKey): the ``InitTracker`` flag. Defaults to ``"is_init"``.
        goal_key (NestedKey, optional): the goal lock, as in :class:`~torchrl_multicalf.MultiCALFModule`: a bool
            ``[*batch, 1]`` entry of the observation the action is taken in (e.g. written by an env transform),
            set where the state is inside the goal set; there the alternative's action is executed and no
            best-seen value is updated. Defaults to ``None`` (no lock).
        observation_key (NestedKey): the entry whose bits at an episode's first step key the counter-based coins
            of ``seed`` (``coin_key="observation"``, the default): the same coins as a
            :class:`~torchrl_multicalf.MultiCALFModule` with the same options draws. Defaults to
            ``"observation"``.
        dtype (torch.dtype): the dtype of the float state and diagnostics, the critics' (a float64 critic needs
            ``torch.float64``; a mismatch is refused at the first step). Defaults to ``torch.float32``.
        state_key (NestedKey): where state and diagnostics live. Defaults to ``"multicalf"``.
        diagnostics (sequence of str, optional): which diagnostics to write. Defaults to all.
        **option_fields: the options one by one (``relax``, ``nu``, ``seed``, ...), when ``options`` is
            not given.

    **Nested guards.** Several transforms may guard one env (e.g. a learned alternative guarded again
    by a controller), each with its own ``state_key``: inverse transforms run last to first, so the
    transform appended last sees the policy's proposal and the one before it sees that transform's
    executed action. Two transforms with one ``state_key`` are refused.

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
        options: MultiCALFOptions | None = None,
        more_bases: Sequence[tuple[TensorDictModuleBase, TensorDictModuleBase]] = (),
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        goal_key: NestedKey | None = None,
        observation_key: NestedKey = "observation",
        dtype: torch.dtype = torch.float32,
        state_key: NestedKey = "multicalf",
        diagnostics: Sequence[str] | None = None,
        stale_keys: Sequence[NestedKey] = STALE_KEYS,
        **option_fields: Any,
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
        self_diagnostics = select_diagnostics(diagnostics)
        stale_keys = [unravel_key(k) for k in stale_keys]
        # the rule computes the choice whenever stale entries may need it, and the transform writes the chosen ones
        computed = (*self_diagnostics, *(("choice",) if stale_keys else ()))
        rule = MultiCALFRule(
            options, num_bases=num_bases, diagnostics=computed, owner="MultiCALFTransform", **option_fields
        )
        if not (isinstance(dtype, torch.dtype) and dtype.is_floating_point):
            raise TypeError(f"dtype must be a floating torch.dtype (the critics'); got {dtype!r}.")
        specs = dict(state_specs(num_bases=num_bases, commit=rule.options.commit, dtype=dtype))
        scalar_dtype = {"use_base": torch.bool, "nonfinite": torch.bool, "choice": torch.int64}
        for name in self_diagnostics:
            if name not in _ACTION_DIAGNOSTICS:
                shape = (num_bases,) if name == "value_base" else (1,)
                specs[name] = Unbounded(shape=shape, dtype=scalar_dtype.get(name, dtype))
        super().__init__(Composite({state_key: Composite(specs)}), default_value=0, expand_specs=True)
        self.rule = rule
        self.diagnostics: tuple[str, ...] = tuple(self_diagnostics)
        self.alt_actor = alt_actor
        self.base_value = base_value
        self.alt_value = alt_value
        self.action_key = unravel_key(action_key)
        self.is_init_key = unravel_key(is_init_key)
        self.goal_key = None if goal_key is None else unravel_key(goal_key)
        self.observation_key = unravel_key(observation_key)
        self.state_key = state_key
        self._prefix = state_key if isinstance(state_key, tuple) else (state_key,)
        # the decision travels from the inverse pass to _step under a key of this transform's own
        self._stash = ("_multicalf_next", *self._prefix)
        self.stale_keys = stale_keys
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

    options = property(lambda self: self.rule.options)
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
        if self.state_key in observation_spec.keys(True):
            raise ValueError(
                f"MultiCALFTransform: the env already has an entry {self.state_key!r} (another MultiCALFTransform or "
                "a primer with this state_key); give each guard its own state_key, e.g. MultiCALFTransform(..., "
                "state_key='guard2')."
            )
        state = self.primers[self.state_key]
        action = parent.full_action_spec_unbatched[self.action_key]
        for name in _ACTION_DIAGNOSTICS:
            if name in self.diagnostics and name not in state.keys():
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
                action_base,
                action_alt,
                value_base,
                value_alt,
                is_init,
                state,
                value_base_at_alt=value_at_alt,
                in_goal=self.rule.goal_flag(tensordict, self.goal_key, is_init),
                observation=tensordict.get(self.observation_key, None) if self.rule.keys_by_observation else None,
            )
            try:
                proposal.copy_(action)
            except RuntimeError as err:
                raise RuntimeError(
                    "MultiCALFTransform records the executed action by overwriting the policy's "
                    f"{self.action_key!r} tensor in place, and that failed ({err}). Make the policy "
                    "return a fresh, writable tensor (e.g. .clone() an expanded constant)."
                ) from err
            if self.stale_keys:
                self._invalidate_stale(tensordict, diagnostics["choice"])
        for name in self.diagnostics:
            next_state.set(name, diagnostics[name])
        tensordict.set(self._stash, next_state)
        return tensordict

    def _invalidate_stale(self, tensordict: TensorDictBase, choice: torch.Tensor) -> None:
        """NaN in the policy's entries about its proposal where another action was executed (``stale_keys``)."""
        executed_proposal = choice == 0  # candidate 0 is the proposal
        batch_dims = choice.dim() - 1
        for key in self.stale_keys:
            entry = tensordict.get(key, None)
            if entry is None or not entry.is_floating_point():
                continue
            if entry.requires_grad:
                raise RuntimeError(
                    f"MultiCALFTransform: the policy wrote {key!r} about its proposed action, and where the guard "
                    "executes another action that entry would describe an action that was not executed (an "
                    "on-policy loss such as PPO would read a stale log-probability). The transform sets it to NaN "
                    "there, in place, which needs the rollout under torch.no_grad() (collectors run so); this one "
                    "records gradients. Collect under torch.no_grad(), or use MultiCALFModule (the combined policy "
                    "is then the policy), or pass stale_keys=() and weight the loss by "
                    f"('next', {self.state_key!r}, 'use_base') yourself."
                )
            mask = executed_proposal.reshape(executed_proposal.shape[:-1] + (1,) * (entry.dim() - batch_dims))
            # in place, as the action: the caller's tensordict (the collector's batch) holds these tensors
            entry.masked_fill_(~mask, torch.nan)

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        stash = tensordict.get(self._stash, None)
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
