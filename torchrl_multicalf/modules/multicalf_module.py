"""Multi-CALF as a TorchRL policy: two actor-critics combined at decision time."""

from __future__ import annotations

from typing import Literal

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs import TensorDictPrimer

from torchrl_multicalf.functional import _check_improvement, _check_nu, multicalf_step
from torchrl_multicalf.keys import STATE_KEYS, make_state_primer
from torchrl_multicalf.modules.tensor_program import TensorProgram, UnsupportedModule
from torchrl_multicalf.schedules import GeometricRelax, RelaxSchedule

__all__ = ["MultiCALFModule", "apply_rule", "compile_branch", "read_state", "run_branch"]


def _single_out_key(value: TensorDictModuleBase, name: str) -> NestedKey:
    out_keys = list(value.out_keys)
    if len(out_keys) != 1:
        raise ValueError(
            f"{name} must write exactly one out_key (its value); got out_keys={out_keys}. "
            "Wrap a TensorDictSequential with selected_out_keys=[<value key>]."
        )
    return unravel_key(out_keys[0])


def _check_module(module, name: str) -> None:
    if not isinstance(module, TensorDictModuleBase):
        raise TypeError(
            f"{name} must be a tensordict.nn.TensorDictModuleBase (e.g. a TensorDictModule); "
            f"got {type(module).__name__}."
        )


def set_rule_options(
    owner,
    *,
    relax: RelaxSchedule | None,
    nu: float,
    improvement: str,
    monotone_guard: bool,
    generator: torch.Generator | None,
    action_key: NestedKey,
    is_init_key: NestedKey,
    state_key: NestedKey,
) -> None:
    """Validates the options shared by the module and the transform and stores them on ``owner``."""
    relax = GeometricRelax() if relax is None else relax
    if not isinstance(relax, RelaxSchedule):
        raise TypeError(
            "relax must be a torchrl_multicalf.schedules.RelaxSchedule (e.g. GeometricRelax()); "
            f"got {type(relax).__name__}."
        )
    _check_nu(nu)
    _check_improvement(improvement)
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator or None; got {type(generator).__name__}.")
    owner.relax = relax
    owner.nu = float(nu)
    owner.improvement = improvement
    owner.monotone_guard = bool(monotone_guard)
    owner.generator = generator
    owner.action_key = unravel_key(action_key)
    owner.is_init_key = is_init_key
    owner.state_key = state_key


def branch_inputs(*modules: TensorDictModuleBase) -> list[NestedKey]:
    """The keys a branch (``modules`` run in order) reads before one of its modules writes them."""
    produced: set = set()
    keys: list = []
    for module in modules:
        keys += [k for k in module.in_keys if k not in produced]
        produced.update(module.out_keys)
    return list(dict.fromkeys(keys))


def compile_branch(owner, enabled: bool, name: str, *modules: TensorDictModuleBase) -> TensorProgram | None:
    """``modules`` as a :class:`TensorProgram` that writes ``owner``'s action and the last module's value.

    ``None`` where the fast path is off or the modules cannot be replayed on tensors; the reason
    goes to ``owner.fast_path_declined[name]``.
    """
    if not enabled:
        owner.fast_path_declined[name] = "fast_path=False"
        return None
    try:
        program = TensorProgram.compile(*modules)
    except UnsupportedModule as err:
        owner.fast_path_declined[name] = str(err)
        return None
    declared = {unravel_key(k) for k in branch_inputs(*modules)}
    undeclared = [k for k in program.in_keys if k not in declared]
    produced = {k for _, _, writes in program.steps for k in writes} | declared
    missing = [k for k in (owner.action_key, unravel_key(modules[-1].out_keys[0])) if k not in produced]
    if undeclared or missing:
        owner.fast_path_declined[name] = (
            f"the program reads {undeclared}, not declared as in_keys" if undeclared else f"nothing writes {missing}"
        )
        return None
    return program


def run_branch(owner, tensordict: TensorDictBase, program: TensorProgram | None, inputs, value_key, *modules):
    """The action and ``value_key`` of one branch: its program where it can run, else its modules.

    ``owner.action_key`` and ``value_key`` are unravelled keys (as :func:`set_rule_options` and
    :func:`_single_out_key` store them), so they index the program's dict directly. A program that
    cannot run this call (see :meth:`TensorProgram.try_call`) counts one in
    ``owner.fast_path_fallbacks``.
    """
    if program is not None:
        out = program.try_call({k: tensordict.get(k) for k in program.in_keys})
        if out is not None:
            return out[owner.action_key], out[value_key]
        owner.fast_path_fallbacks += 1
    branch = tensordict.select(*inputs, strict=False)
    for module in modules:
        branch = module(branch)
    return branch.get(owner.action_key), branch.get(value_key)


def read_state(state: TensorDictBase) -> dict[str, torch.Tensor | None]:
    """The per-env state entries (:data:`~torchrl_multicalf.keys.STATE_KEYS`), ``None`` where missing."""
    return {name: state.get(name, None) for name in STATE_KEYS}


def apply_rule(
    owner,
    state: TensorDictBase,
    values: dict,
    is_init: torch.Tensor,
    action_base: torch.Tensor,
    action_alt: torch.Tensor,
    value_base: torch.Tensor,
    value_alt: torch.Tensor,
) -> tuple[torch.Tensor, dict[str, torch.Tensor], TensorDictBase]:
    """Draws the coins and runs :func:`multicalf_step` with ``owner``'s options and per-env state.

    ``values`` are ``state``'s entries as :func:`read_state` returns them. Shared by
    :class:`MultiCALFModule` and :class:`~torchrl_multicalf.MultiCALFTransform`. Returns the
    executed action, the per-step diagnostics and the next state (a tensordict shaped like
    ``state``).
    """
    uniform = torch.rand(is_init.shape, generator=owner.generator, device=value_base.device, dtype=value_base.dtype)
    out = multicalf_step(
        action_base=action_base,
        action_alt=action_alt,
        value_base=value_base,
        value_alt=value_alt,
        is_init=is_init,
        step=values["step"],
        base_count=values["base_count"],
        v_dagger_base=values["v_dagger_base"],
        v_dagger_alt=values["v_dagger_alt"],
        value_base_init=values["value_base_init"],
        rho_fn=owner.relax,
        uniform=uniform,
        nu=owner.nu,
        improvement=owner.improvement,
        monotone_guard=owner.monotone_guard,
    )
    diagnostics = {
        "use_base": out.use_base,
        "nonfinite": out.nonfinite,
        "rho": out.rho,
        "value_base": value_base,
        "value_alt": value_alt,
        "uniform": uniform,
        "action_base": action_base,
        "action_alt": action_alt,
    }
    next_state = TensorDict(
        {
            "v_dagger_base": out.next_v_dagger_base,
            "v_dagger_alt": out.next_v_dagger_alt,
            "step": out.next_step,
            "base_count": out.next_base_count,
            "value_base_init": out.value_base_init,
        },
        batch_size=state.batch_size,
        device=state.device,
    )
    return out.action, diagnostics, next_state


class MultiCALFModule(TensorDictModuleBase):
    r"""Combines a base and an alternative actor-critic with Multi-CALF's switching rule.

    At each step, per env, both branches run on their own copy of the input (each actor, then its
    value module, so a Q-critic sees that branch's action), and Algorithm 1 of the paper picks the
    executed action: the base action with probability :math:`\rho_t` when the base critic's
    relative improvement over its best-seen value :math:`v^\dagger_b` beats the alternative's,
    else the alternative's (see :func:`~torchrl_multicalf.functional.multicalf_select`).
    Because :math:`\sum_t \rho_t < \infty`, the base acts finitely often and the combination
    inherits the alternative's goal-reaching guarantee (Theorem 1).

    Per-env state lives in the tensordict under ``state_key``: ``v_dagger_base``,
    ``v_dagger_alt``, ``step`` (int64), ``base_count`` (int64, base actions this episode) and
    ``value_base_init``. The module reads them at the root and writes them to
    ``("next", state_key, ...)``; the env needs an :class:`~torchrl.envs.InitTracker` and
    :meth:`make_tensordict_primer` so they exist and reset per env. Where ``is_init`` is set the
    episode starts as in Algorithm 1: :math:`v^\dagger := V(S_0)` for both critics, ``step := 0``.

    Each call also writes, under ``state_key``, the diagnostics ``use_base``, ``nonfinite``
    (a critic value was NaN/inf, so the alternative was used), ``rho``, ``value_base``,
    ``value_alt``, ``uniform``, ``action_base`` and ``action_alt``, and the executed action to
    ``action_key``.

    Args:
        base_actor (TensorDictModuleBase): the base policy :math:`\pi_b`, writing ``action_key``.
        base_value (TensorDictModuleBase): its critic (one out_key), e.g. a
            :class:`~torchrl_multicalf.modules.TwinQValue` for TD3.
        alt_actor (TensorDictModuleBase): the alternative policy :math:`\pi_a`.
        alt_value (TensorDictModuleBase): its critic (one out_key), e.g. PPO's ``ValueOperator``.

    Keyword Args:
        relax (RelaxSchedule): :math:`\rho_t`. Defaults to ``GeometricRelax(0.8, 0.99)``.
        nu (float): threshold for updating :math:`v^\dagger`. Defaults to ``0.01``.
        improvement (str): ``"relative"`` or ``"paper"``. Defaults to ``"relative"``.
        monotone_guard (bool): set :math:`\rho_t = 0` where :math:`V_b(s) < V_b(S_0)`
            (Theorem 2's condition). Defaults to ``False``.
        generator (torch.Generator, optional): source of the acceptance coins. Defaults to
            ``None`` (the global RNG).
        action_key (NestedKey): action entry of both actors and of the output. Defaults to ``"action"``.
        is_init_key (NestedKey): the ``InitTracker`` flag. Defaults to ``"is_init"``.
        state_key (NestedKey): where state and diagnostics live. Defaults to ``"multicalf"``.
        fast_path (bool): run each branch as a
            :class:`~torchrl_multicalf.modules.tensor_program.TensorProgram` on plain tensors
            where it can (same outputs, a fraction of the TensorDict overhead; see
            ``docs/benchmarks.md``). A branch it cannot compile runs its modules, with the reason in
            :attr:`fast_path_declined`; a call it cannot replay (a distribution sampling under
            ``RANDOM`` exploration, ``set_skip_existing``) runs the modules and counts one in
            :attr:`fast_path_fallbacks`. Defaults to ``True``.

    Examples:
        >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
        >>> from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv
        >>> policy = MultiCALFModule(
        ...     ConstantActor([1.0]), LinearValue([1.0, 0.0]),   # base: value grows with t
        ...     ConstantActor([-1.0]), LinearValue([0.0, 0.0]),  # alternative: flat value
        ...     relax=GeometricRelax(p_relax=1.0, decay=0.5), generator=torch.Generator().manual_seed(0),
        ... )
        >>> env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
        >>> ro = env.rollout(5, policy, break_when_any_done=False)
        >>> ro["multicalf", "step"].squeeze(-1).tolist()
        [[0, 1, 2, 0, 1], [0, 1, 2, 3, 4]]
        >>> ro["multicalf", "use_base"].squeeze(-1).tolist()
        [[False, True, False, False, True], [False, True, False, False, False]]
        >>> ro["action"].squeeze(-1).tolist()
        [[-1.0, 1.0, -1.0, -1.0, 1.0], [-1.0, 1.0, -1.0, -1.0, -1.0]]
        >>> ro["next", "multicalf", "base_count"][:, -1].flatten().tolist()
        [1, 1]
    """

    def __init__(
        self,
        base_actor: TensorDictModuleBase,
        base_value: TensorDictModuleBase,
        alt_actor: TensorDictModuleBase,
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
        super().__init__()
        for module, name in (
            (base_actor, "base_actor"),
            (base_value, "base_value"),
            (alt_actor, "alt_actor"),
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
        self.base_actor = base_actor
        self.base_value = base_value
        self.alt_actor = alt_actor
        self.alt_value = alt_value
        self.base_value_key = _single_out_key(base_value, "base_value")
        self.alt_value_key = _single_out_key(alt_value, "alt_value")
        self._base_inputs = branch_inputs(base_actor, base_value)
        self._alt_inputs = branch_inputs(alt_actor, alt_value)
        self.fast_path_declined: dict[str, str] = {}
        self.fast_path_fallbacks = 0
        self._base_program = compile_branch(self, fast_path, "base", base_actor, base_value)
        self._alt_program = compile_branch(self, fast_path, "alt", alt_actor, alt_value)
        state_in = [self._key(name) for name in STATE_KEYS]
        self.in_keys = list(dict.fromkeys([*self._base_inputs, *self._alt_inputs, is_init_key, *state_in]))
        self.out_keys = [
            action_key,
            *[self._key(n) for n in ("use_base", "nonfinite", "rho", "value_base", "value_alt", "uniform")],
            self._key("action_base"),
            self._key("action_alt"),
            *[("next", *self._key(name)) for name in STATE_KEYS],
        ]

    def _key(self, name: str) -> tuple[str, ...]:
        prefix = self.state_key if isinstance(self.state_key, tuple) else (self.state_key,)
        return (*prefix, name)

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """The ``TensorDictPrimer`` that registers and resets this module's per-env state.

        Append it to the env together with :class:`~torchrl.envs.InitTracker`.
        ``torchrl.modules.utils.get_primers_from_module`` finds it too.
        """
        return make_state_primer(self.state_key)

    @property
    def fast_path(self) -> dict[str, bool]:
        """Whether each branch (``"base"``, ``"alt"``) runs as a tensor program."""
        return {"base": self._base_program is not None, "alt": self._alt_program is not None}

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get(self.is_init_key, None)
        state = tensordict.get(self.state_key, None)
        values = read_state(state) if state is not None else None
        if is_init is None or values is None or any(v is None for v in values.values()):
            missing = self.is_init_key if is_init is None else self.state_key
            raise KeyError(
                f"MultiCALFModule: {missing!r} not found in the input tensordict. Add "
                "InitTracker() and policy.make_tensordict_primer() to the env, e.g. "
                "env.append_transform(Compose(InitTracker(), policy.make_tensordict_primer()))."
            )
        action_base, value_base = run_branch(
            self,
            tensordict,
            self._base_program,
            self._base_inputs,
            self.base_value_key,
            self.base_actor,
            self.base_value,
        )
        action_alt, value_alt = run_branch(
            self, tensordict, self._alt_program, self._alt_inputs, self.alt_value_key, self.alt_actor, self.alt_value
        )
        action, diagnostics, next_state = apply_rule(
            self, state, values, is_init, action_base, action_alt, value_base, value_alt
        )
        tensordict.set(self.action_key, action)
        # set() per entry: update() with a dict goes through TensorDict.from_any, which is slow here
        for name, value in diagnostics.items():
            state.set(name, value)
        tensordict.set(("next", self.state_key), next_state)
        return tensordict

    def extra_repr(self) -> str:
        return (
            f"relax={self.relax!r}, nu={self.nu}, improvement={self.improvement!r}, "
            f"monotone_guard={self.monotone_guard}, state_key={self.state_key!r}"
        )
