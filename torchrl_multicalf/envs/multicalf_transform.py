"""Multi-CALF on the env side: a transform that overrides a base policy's proposals."""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from torchrl_multicalf.keys import DIAGNOSTIC_KEYS, STATE_KEYS, state_specs
from torchrl_multicalf.modules.multicalf_module import (
    _check_module,
    _single_out_key,
    apply_rule,
    branch_inputs,
    compile_branch,
    read_state,
    run_branch,
    set_rule_options,
)
from torchrl_multicalf.schedules import RelaxSchedule

__all__ = ["MultiCALFTransform"]

_STASH = "_multicalf_next"


class MultiCALFTransform(Transform):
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
    ``(state_key, "action_base")``. The other diagnostics of
    :class:`~torchrl_multicalf.MultiCALFModule` (``use_base``, ``rho``, ``value_base``,
    ``value_alt``, ``uniform``, ``nonfinite``, ``action_alt``) are written the same way, into
    entries this transform registers, and its state (``v_dagger_base``, ``v_dagger_alt``,
    ``step``, ``base_count``, ``value_base_init``) goes to ``("next", state_key, ...)`` and is
    reset per env. This departs from TorchRL's usual inverse transforms, which leave the
    policy's action untouched, on purpose. Consequences: the policy's action tensor must be
    writable (a fresh tensor each step, as every TorchRL actor returns), and the transform must
    wrap the batched env (not sit inside the workers of a :class:`~torchrl.envs.ParallelEnv`,
    whose root tensordicts are not the caller's). An :class:`~torchrl.envs.InitTracker`
    must be in the same env.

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
        generator (torch.Generator, optional): source of the coins. Defaults to ``None``.
        action_key (NestedKey): the action entry. Defaults to ``"action"``.
        is_init_key (NestedKey): the ``InitTracker`` flag. Defaults to ``"is_init"``.
        state_key (NestedKey): where state and diagnostics live. Defaults to ``"multicalf"``.
        fast_path (bool): run the critics and the alternative actor as
            :class:`~torchrl_multicalf.modules.tensor_program.TensorProgram` where they compile, as
            :class:`~torchrl_multicalf.MultiCALFModule` does (:attr:`fast_path_declined`,
            :attr:`fast_path_fallbacks`). Defaults to ``True``.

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
        >>> ro["multicalf", "action_base"].squeeze(-1).tolist()  # proposed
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
        generator: torch.Generator | None = None,
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        state_key: NestedKey = "multicalf",
        fast_path: bool = True,
    ) -> None:
        super().__init__(in_keys=[], out_keys=[])
        for module, name in (
            (alt_actor, "alt_actor"),
            (base_value, "base_value"),
            (alt_value, "alt_value"),
        ):
            _check_module(module, name)
        set_rule_options(
            self,
            relax=relax,
            nu=nu,
            improvement=improvement,
            monotone_guard=monotone_guard,
            generator=generator,
            action_key=action_key,
            is_init_key=is_init_key,
            state_key=state_key,
        )
        self.alt_actor = alt_actor
        self.base_value = base_value
        self.alt_value = alt_value
        self.base_value_key = _single_out_key(base_value, "base_value")
        self.alt_value_key = _single_out_key(alt_value, "alt_value")
        self._alt_inputs = branch_inputs(alt_actor, alt_value)
        self._base_inputs = list(dict.fromkeys([*base_value.in_keys, action_key]))
        self.fast_path_declined: dict[str, str] = {}
        self.fast_path_fallbacks = 0
        self._base_program = compile_branch(self, fast_path, "base", base_value)
        self._alt_program = compile_branch(self, fast_path, "alt", alt_actor, alt_value)

    # ------------------------------------------------------------------ specs and reset
    def _require_parent(self):
        parent = self.parent
        if parent is None:
            raise RuntimeError(
                "MultiCALFTransform needs a parent env: use it inside a TransformedEnv "
                "(e.g. env.append_transform(Compose(InitTracker(), MultiCALFTransform(...)))), "
                "not in a replay buffer or on its own."
            )
        return parent

    def _state_composite(self, batch_size: torch.Size, device, action_spec) -> Composite:
        specs = {name: spec.expand(*batch_size, 1) for name, spec in state_specs(device).items()}
        scalar = {"use_base": torch.bool, "nonfinite": torch.bool}
        for name in DIAGNOSTIC_KEYS:
            if name in ("action_base", "action_alt"):
                specs[name] = Unbounded(shape=action_spec.shape, dtype=action_spec.dtype, device=device)
            else:
                specs[name] = Unbounded(shape=(*batch_size, 1), dtype=scalar.get(name, torch.float32), device=device)
        return Composite(specs, shape=batch_size, device=device)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        parent = self._require_parent()
        action_spec = parent.full_action_spec[self.action_key]
        observation_spec[self.state_key] = self._state_composite(
            parent.batch_size, observation_spec.device, action_spec
        )
        return observation_spec

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        parent = self._require_parent()
        spec = self._state_composite(parent.batch_size, parent.device, parent.full_action_spec[self.action_key])
        fresh = spec.zero()
        previous = tensordict.get(self.state_key, None) if tensordict is not None else None
        reset = tensordict.get("_reset", None) if tensordict is not None else None
        if previous is not None and reset is not None:
            fresh = fresh.apply(
                lambda new, old: torch.where(reset.reshape(reset.shape + (1,) * (new.dim() - reset.dim())), new, old),
                previous.select(*fresh.keys()),
            )
        tensordict_reset.set(self.state_key, fresh)
        return tensordict_reset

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
        with torch.no_grad():
            _, value_base = run_branch(
                self, tensordict, self._base_program, self._base_inputs, self.base_value_key, self.base_value
            )
            action_alt, value_alt = run_branch(
                self,
                tensordict,
                self._alt_program,
                self._alt_inputs,
                self.alt_value_key,
                self.alt_actor,
                self.alt_value,
            )
            action_base = proposal.clone()
            action, diagnostics, next_state = apply_rule(
                self, state, read_state(state), is_init, action_base, action_alt, value_base, value_alt
            )
            try:
                proposal.copy_(action)
                for name, value in diagnostics.items():
                    state.get(name).copy_(value)
            except RuntimeError as err:
                raise RuntimeError(
                    "MultiCALFTransform records the executed action by overwriting the policy's "
                    f"{self.action_key!r} tensor in place, and that failed ({err}). Make the policy "
                    "return a fresh, writable tensor (e.g. .clone() an expanded constant)."
                ) from err
        for name, value in diagnostics.items():
            next_state.set(name, value.clone())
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

    def extra_repr(self) -> str:
        return f"relax={self.relax!r}, nu={self.nu}, improvement={self.improvement!r}, state_key={self.state_key!r}"


assert set(STATE_KEYS).isdisjoint(DIAGNOSTIC_KEYS)
