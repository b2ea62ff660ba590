"""Multi-CALF as a TorchRL policy: two actor-critics combined at decision time."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs import TensorDictPrimer

from torchrl_multicalf.keys import STATE_KEYS, make_state_primer
from torchrl_multicalf.modules.branch import TensorDictBranch, check_module
from torchrl_multicalf.modules.rule import MultiCALFRule
from torchrl_multicalf.schedules import RelaxSchedule

__all__ = ["MultiCALFModule"]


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
            :class:`~torchrl_multicalf.TwinQValue` for TD3.
        alt_actor (TensorDictModuleBase): the alternative policy :math:`\pi_a`.
        alt_value (TensorDictModuleBase): its critic (one out_key), e.g. PPO's ``ValueOperator``.

    Keyword Args:
        relax (RelaxSchedule): :math:`\rho_t`. Defaults to ``GeometricRelax(0.8, 0.99)``.
        nu (float): threshold for updating :math:`v^\dagger`. Defaults to ``0.01``.
        improvement (str): ``"relative"`` or ``"paper"``. Defaults to ``"relative"``.
        monotone_guard (bool): set :math:`\rho_t = 0` where :math:`V_b(s) < V_b(S_0)`
            (Theorem 2's condition). Defaults to ``False``.
        seed (int, optional): counter-based coins (:func:`~torchrl_multicalf.modules.rule.counter_coins`):
            the same decisions for the same seed whatever the process layout, and nothing to share
            between collector workers. Defaults to ``None``.
        generator (torch.Generator, optional): draw the coins from this generator (single process
            only). Defaults to ``None``: the global RNG unless ``seed`` is given.
        action_key (NestedKey): action entry of both actors and of the output. Defaults to ``"action"``.
        is_init_key (NestedKey): the ``InitTracker`` flag. Defaults to ``"is_init"``.
        state_key (NestedKey): where state and diagnostics live. Defaults to ``"multicalf"``.
        diagnostics (sequence of str, optional): which of
            :data:`~torchrl_multicalf.keys.DIAGNOSTIC_KEYS` to write. Defaults to all of them.

    **Compiling.** The module is ``fullgraph``-compilable: ``torch.compile(policy, fullgraph=True)``
    or ``Collector(..., compile_policy={"fullgraph": True})``. On a CPU this needs a C++ compiler
    (gcc), costs about 5-25 s on the first call, and compiles again for each new batch shape (and
    exploration type); see ``docs/benchmarks.md`` for what it saves. For deployment without
    TorchRL see :func:`~torchrl_multicalf.export_policy`.

    **Input checks.** Each value must have shape ``[*batch, 1]`` and both actions one shape
    ``[*batch, *action]``; anything else raises a ``ValueError`` naming the module and the shapes.

    Examples:
        >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
        >>> from torchrl_multicalf import GeometricRelax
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
        seed: int | None = None,
        generator: torch.Generator | None = None,
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        state_key: NestedKey = "multicalf",
        diagnostics: Sequence[str] | None = None,
    ) -> None:
        super().__init__()
        for module, name in (
            (base_actor, "base_actor"),
            (base_value, "base_value"),
            (alt_actor, "alt_actor"),
            (alt_value, "alt_value"),
        ):
            check_module(module, name)
        self.rule = MultiCALFRule(
            relax=relax,
            nu=nu,
            improvement=improvement,
            monotone_guard=monotone_guard,
            seed=seed,
            generator=generator,
            diagnostics=diagnostics,
            owner="MultiCALFModule",
        )
        self.base_actor = base_actor
        self.base_value = base_value
        self.alt_actor = alt_actor
        self.alt_value = alt_value
        self.action_key = unravel_key(action_key)
        self.is_init_key = unravel_key(is_init_key)
        self.state_key = state_key
        self._base = TensorDictBranch("base", base_actor, base_value, action_key=action_key)
        self._alt = TensorDictBranch("alt", alt_actor, alt_value, action_key=action_key)
        self._names = {**self._base.describe(), **self._alt.describe()}
        state_in = [self._key(name) for name in STATE_KEYS]
        self.in_keys = list(dict.fromkeys([*self._base.in_keys, *self._alt.in_keys, self.is_init_key, *state_in]))
        self.out_keys = [
            self.action_key,
            *[self._key(n) for n in self.rule.diagnostics],
            *[("next", *self._key(name)) for name in STATE_KEYS],
        ]

    # the rule's options, readable on the module as before
    relax = property(lambda self: self.rule.relax)
    nu = property(lambda self: self.rule.nu)
    improvement = property(lambda self: self.rule.improvement)
    monotone_guard = property(lambda self: self.rule.monotone_guard)

    def _key(self, name: str) -> tuple[str, ...]:
        prefix = self.state_key if isinstance(self.state_key, tuple) else (self.state_key,)
        return (*prefix, name)

    def make_tensordict_primer(self) -> TensorDictPrimer:
        """The ``TensorDictPrimer`` that registers and resets this module's per-env state.

        Append it to the env together with :class:`~torchrl.envs.InitTracker`.
        ``torchrl.modules.utils.get_primers_from_module`` finds it too.
        """
        return make_state_primer(self.state_key)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get(self.is_init_key, None)
        state = tensordict.get(self.state_key, None)
        if is_init is None or state is None or any(name not in state.keys() for name in STATE_KEYS):
            missing = self.is_init_key if is_init is None else self.state_key
            raise KeyError(
                f"MultiCALFModule: {missing!r} not found in the input tensordict. Add "
                "InitTracker() and policy.make_tensordict_primer() to the env, e.g. "
                "env.append_transform(Compose(InitTracker(), policy.make_tensordict_primer()))."
            )
        action_base, value_base = self._base(tensordict)
        action_alt, value_alt = self._alt(tensordict)
        batch_shape = is_init.shape[:-1]
        self.rule.check_inputs(batch_shape, action_base, action_alt, value_base, value_alt, names=self._names)
        action, diagnostics, next_state = self.rule(action_base, action_alt, value_base, value_alt, is_init, state)
        tensordict.set(self.action_key, action)
        for name, value in diagnostics.items():
            state.set(name, value)
        tensordict.set(("next", self.state_key), next_state)
        return tensordict

    def extra_repr(self) -> str:
        return f"state_key={self.state_key!r}"
