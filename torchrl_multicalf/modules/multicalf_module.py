"""Multi-CALF as a TorchRL policy: two actor-critics combined at decision time."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key
from torchrl.envs import TensorDictPrimer

from torchrl_multicalf.keys import make_state_primer
from torchrl_multicalf.modules.branch import TensorDictBranch, check_module
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.modules.rule import MultiCALFRule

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

    **More than one base candidate.** :meth:`from_policies` (or sequences of K actors and K critics as
    ``base_actor`` and ``base_value``) combines K base candidates with one alternative: every critic
    is evaluated, each candidate keeps its own :math:`v^\dagger` (``v_dagger_base`` and
    ``value_base_init`` then have K entries per env), and the candidate that beats the alternative
    by the largest margin is accepted with probability :math:`\rho_t`. One :math:`\rho_t` for all,
    so ``relax.total()`` still bounds the expected number of non-alternative actions
    (``base_count``). The diagnostic ``choice`` (int64) is the acting candidate's index, K for the
    alternative; ``use_base = choice < K``. With K = 1 it is the two-policy rule.

    Args:
        base_actor (TensorDictModuleBase or sequence): the base policy :math:`\pi_b`, writing
            ``action_key`` (or K candidates).
        base_value (TensorDictModuleBase or sequence): its critic (one out_key), e.g. a
            :class:`~torchrl_multicalf.TwinQValue` for TD3 (or one per candidate).
        alt_actor (TensorDictModuleBase): the alternative policy :math:`\pi_a`.
        alt_value (TensorDictModuleBase): its critic (one out_key), e.g. PPO's ``ValueOperator``.

    Keyword Args:
        options (MultiCALFOptions, optional): the rule's options
            (:class:`~torchrl_multicalf.modules.options.MultiCALFOptions`: ``relax``, ``nu``,
            ``improvement``, ``monotone_guard``, ``comparator``, ``seed``, ``generator``, ``coin_key``, ``commit``,
            ``acceptance``, ``value_clip``),
            held by the module's rule. Defaults to ``None``: built from ``**option_fields``.
        **option_fields: those options one by one (e.g. ``relax=GeometricRelax(0.8, 0.99), nu=0.01,
            seed=0``), when ``options`` is not given. ``seed`` gives counter-based coins
            (:func:`~torchrl_multicalf.modules.rule.counter_coins`): the same decisions for the same seed
            whatever the process layout or compile mode; ``generator`` draws them from a
            ``torch.Generator`` (single process, eager only); neither: the global RNG.
        action_key (NestedKey): action entry of both actors and of the output. Defaults to ``"action"``.
        is_init_key (NestedKey): the ``InitTracker`` flag. Defaults to ``"is_init"``.
        state_key (NestedKey): where state and diagnostics live. Defaults to ``"multicalf"``.
        goal_key (NestedKey, optional): the goal lock: a bool ``[*batch, 1]`` entry, set where the state is inside
            the goal set, where the alternative then always acts and no best-seen value is updated (the CALF
            wrapper's rule has it; :class:`~torchrl_multicalf.envs.GoalFlag` writes it). Defaults to ``None``
            (no lock).
        observation_key (NestedKey): the entry whose bits at an episode's first step key the counter-based coins
            of ``seed`` (``coin_key="observation"``, the default). Defaults to ``"observation"``.
        diagnostics (sequence of str, optional): which of
            :data:`~torchrl_multicalf.keys.DIAGNOSTIC_KEYS` to write. Defaults to all of them. Each
            one is an entry that the env's transforms, ``step_mdp`` and a rollout's final stack carry
            every step: a compiled Hopper rollout at batch 1 ran at 0.77x the TD3 actor's frames/s
            with all nine and 0.89x with ``("use_base",)`` (``docs/benchmarks.md``).

    **Compiling.** The module is ``fullgraph``-compilable. The one-liner is
    :func:`~torchrl_multicalf.compile_policy` (``torch.compile(policy, fullgraph=True,
    dynamic=False)`` that checks only the guards a policy step depends on, see
    :func:`~torchrl_multicalf.policy_guard_filter`);
    plain ``torch.compile(policy, fullgraph=True)`` and ``Collector(..., compile_policy=...)``
    work too. On a CPU compiling needs a C++ compiler (gcc), costs about 5-25 s on the first call,
    and compiles again for each new batch shape and exploration type; see ``docs/benchmarks.md``
    for what it saves. For deployment without TorchRL see :func:`~torchrl_multicalf.export_policy`.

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
        base_actor: TensorDictModuleBase | Sequence[TensorDictModuleBase],
        base_value: TensorDictModuleBase | Sequence[TensorDictModuleBase],
        alt_actor: TensorDictModuleBase,
        alt_value: TensorDictModuleBase,
        *,
        options: MultiCALFOptions | None = None,
        action_key: NestedKey = "action",
        is_init_key: NestedKey = "is_init",
        state_key: NestedKey = "multicalf",
        diagnostics: Sequence[str] | None = None,
        goal_key: NestedKey | None = None,
        observation_key: NestedKey = "observation",
        **option_fields: Any,
    ) -> None:
        super().__init__()
        base_actors = list(base_actor) if isinstance(base_actor, Sequence) else [base_actor]
        base_values = list(base_value) if isinstance(base_value, Sequence) else [base_value]
        if not base_actors or len(base_actors) != len(base_values):
            raise ValueError(
                f"base_actor and base_value must be one module each or sequences of the same length K >= 1; got "
                f"{len(base_actors)} actors and {len(base_values)} critics."
            )
        many = len(base_actors) > 1
        for k, (actor, value) in enumerate(zip(base_actors, base_values, strict=True)):
            check_module(actor, f"base_actor[{k}]" if many else "base_actor")
            check_module(value, f"base_value[{k}]" if many else "base_value")
        check_module(alt_actor, "alt_actor")
        check_module(alt_value, "alt_value")
        self.rule = MultiCALFRule(
            options, num_bases=len(base_actors), diagnostics=diagnostics, owner="MultiCALFModule", **option_fields
        )
        self.action_key = unravel_key(action_key)
        self.base_actor = base_actors[0]
        self.base_value = base_values[0]
        # candidates 1..K-1 (empty for K = 1, so a two-policy module's state_dict keeps its keys)
        self.more_base_actors = torch.nn.ModuleList(base_actors[1:])
        self.more_base_values = torch.nn.ModuleList(base_values[1:])
        self.alt_actor = alt_actor
        self.alt_value = alt_value
        self.is_init_key = unravel_key(is_init_key)
        self.goal_key = None if goal_key is None else unravel_key(goal_key)
        self.observation_key = unravel_key(observation_key)
        self.state_key = state_key
        self._bases = [
            TensorDictBranch(f"base{k}" if many else "base", a, v, action_key=action_key)
            for k, (a, v) in enumerate(zip(base_actors, base_values, strict=True))
        ]
        self._alt = TensorDictBranch("alt", alt_actor, alt_value, action_key=action_key)
        value_names = [f"base_value[{k}]" if many else "base_value" for k in range(len(base_values))]
        self._at_alt = self.rule.critic_branches(base_values, self.action_key, value_names)
        self._names = [{**b.describe("base"), **self._alt.describe()} for b in self._bases]
        state_in = [self._key(name) for name in self.rule.state_keys]
        branch_keys = [k for b in self._bases for k in b.in_keys]
        goal = [] if self.goal_key is None else [self.goal_key]
        goal += [self.observation_key] if self.rule.keys_by_observation else []
        self.in_keys = list(dict.fromkeys([*branch_keys, *self._alt.in_keys, self.is_init_key, *goal, *state_in]))
        self.out_keys = [
            self.action_key,
            *[self._key(n) for n in self.rule.diagnostics],
            *[("next", *self._key(name)) for name in self.rule.state_keys],
        ]

    @classmethod
    def from_policies(
        cls,
        bases: Sequence[tuple[TensorDictModuleBase, TensorDictModuleBase]],
        alternative: tuple[TensorDictModuleBase, TensorDictModuleBase],
        **rule_options: Any,
    ) -> MultiCALFModule:
        """K >= 1 base candidates ``(actor, value)`` and one alternative ``(actor, value)``.

        ``rule_options`` are the keyword arguments of the constructor (``relax``, ``nu``, ``comparator``,
        ``seed``, ...). With one base it is ``MultiCALFModule(*bases[0], *alternative, **rule_options)``.

        Examples:
            >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
            >>> from torchrl_multicalf import GeometricRelax
            >>> from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv
            >>> policy = MultiCALFModule.from_policies(
            ...     [(ConstantActor([1.0]), LinearValue([1.0, 0.0])),    # V_0 = t
            ...      (ConstantActor([2.0]), LinearValue([2.0, 0.0]))],   # V_1 = 2t
            ...     (ConstantActor([-1.0]), LinearValue([0.0, 0.0])),   # the alternative: flat value
            ...     relax=GeometricRelax(p_relax=1.0, decay=0.5), seed=4,
            ... )
            >>> env = TransformedEnv(MockEnv([5]), Compose(InitTracker(), policy.make_tensordict_primer()))
            >>> ro = env.rollout(4, policy)
            >>> ro["multicalf", "choice"].flatten().tolist()   # 2 is the alternative; a tie goes to 0
            [2, 1, 0, 2]
            >>> ro["next", "multicalf", "v_dagger_base"][0, :3].tolist()   # one best-seen value per candidate
            [[0.0, 0.0], [1.0, 2.0], [2.0, 4.0]]
        """
        bases = list(bases)
        if not bases or any(not isinstance(b, (tuple, list)) or len(b) != 2 for b in bases):
            raise ValueError(f"bases must be a non-empty sequence of (actor, value) pairs; got {bases!r}.")
        if not isinstance(alternative, (tuple, list)) or len(alternative) != 2:
            raise ValueError(f"alternative must be one (actor, value) pair; got {alternative!r}.")
        actors = [a for a, _ in bases]
        values = [v for _, v in bases]
        if len(bases) == 1:
            return cls(actors[0], values[0], *alternative, **rule_options)
        return cls(actors, values, *alternative, **rule_options)

    @property
    def num_bases(self) -> int:
        """The number of base candidates K."""
        return self.rule.num_bases

    # the rule's options, readable on the module
    options = property(lambda self: self.rule.options)
    relax = property(lambda self: self.rule.relax)
    nu = property(lambda self: self.rule.nu)
    improvement = property(lambda self: self.rule.improvement)
    monotone_guard = property(lambda self: self.rule.monotone_guard)

    def _key(self, name: str) -> tuple[str, ...]:
        return (*self._key_prefix(), name)

    def initial_state(
        self, batch_size: Sequence[int] | torch.Size, *, device=None, dtype: torch.dtype = torch.float32
    ) -> TensorDict:
        """The input of an episode's first step outside a TorchRL env: ``is_init`` set and the state at zero.

        For a plain loop (a Gymnasium env stepped by hand, a robot's control loop): add the observation, call
        the policy, act with ``"action"``, and carry the state on with :meth:`next_state`. A TorchRL env does
        this itself with :class:`~torchrl.envs.InitTracker` and :meth:`make_tensordict_primer`.

        Args:
            batch_size (sequence of int): the number of envs stepped together, e.g. ``[1]``.

        Keyword Args:
            device (torch.device, optional): where the state lives. Defaults to ``None`` (CPU).
            dtype (torch.dtype): the float state's dtype, the critics'. Defaults to ``torch.float32``.

        Examples:
            >>> import gymnasium as gym
            >>> from torchrl_multicalf import GeometricRelax
            >>> from torchrl_multicalf.controllers import EnergySwingUpController
            >>> from torchrl_multicalf.testing import ConstantActor, LinearValue
            >>> policy = MultiCALFModule(ConstantActor([2.0]), LinearValue([0.0, 0.0, 1.0]),   # base: push
            ...                          EnergySwingUpController(), LinearValue([1.0, 0.0, 0.0]),
            ...                          relax=GeometricRelax(1.0, 0.9), nu=0.01, seed=0)
            >>> env = gym.make("Pendulum-v1")
            >>> obs, _ = env.reset(seed=0)
            >>> td = policy.initial_state([1])
            >>> for t in range(5):
            ...     td["observation"] = torch.as_tensor(obs).unsqueeze(0)
            ...     td = policy(td)
            ...     obs, reward, terminated, truncated, _ = env.step(td["action"][0].numpy())
            ...     td = policy.next_state(td)
            >>> td["is_init"].tolist(), td["multicalf", "step"].tolist()
            ([[False]], [[5]])
        """
        batch = torch.Size(batch_size)
        return TensorDict(
            {
                self.is_init_key: torch.ones((*batch, 1), dtype=torch.bool, device=device),
                self.state_key: self.rule.zero_state(batch, device=device, dtype=dtype),
            },
            batch_size=batch,
            device=device,
        )

    def next_state(self, tensordict: TensorDictBase) -> TensorDict:
        """The next step's input after a call in a plain loop: ``is_init`` cleared and the state from
        ``("next", state_key)``; at an episode's end start again from :meth:`initial_state` (or set ``is_init``).

        Examples:
            >>> from torchrl_multicalf.testing import ConstantActor, LinearValue
            >>> policy = MultiCALFModule(ConstantActor([1.0]), LinearValue([1.0, 0.0]),
            ...                          ConstantActor([-1.0]), LinearValue([0.0, 0.0]), seed=0)
            >>> td = policy(policy.initial_state([2]).set("observation", torch.zeros(2, 2)))
            >>> nxt = policy.next_state(td)
            >>> nxt["is_init"].tolist(), nxt["multicalf", "step"].tolist(), sorted(nxt.keys())
            ([[False], [False]], [[1], [1]], ['is_init', 'multicalf'])
        """
        state = tensordict.get(("next", *self._key_prefix()), None)
        if state is None:
            raise KeyError(
                f"MultiCALFModule.next_state: {('next', self.state_key)!r} not found; call the policy on the "
                "tensordict first (it writes the next state there)."
            )
        is_init = tensordict.get(self.is_init_key)
        return TensorDict(
            {self.is_init_key: torch.zeros_like(is_init), self.state_key: state.clone()},
            batch_size=tensordict.batch_size,
            device=tensordict.device,
        )

    def _key_prefix(self) -> tuple[str, ...]:
        return self.state_key if isinstance(self.state_key, tuple) else (self.state_key,)

    def make_tensordict_primer(self, *, dtype: torch.dtype = torch.float32) -> TensorDictPrimer:
        """The ``TensorDictPrimer`` that registers and resets this module's per-env state.

        Append it to the env together with :class:`~torchrl.envs.InitTracker`.
        ``torchrl.modules.utils.get_primers_from_module`` finds it too.

        Keyword Args:
            dtype (torch.dtype): the float state's dtype, the critics' (a mismatch is refused at the first
                step). Defaults to ``torch.float32``.
        """
        return make_state_primer(self.state_key, num_bases=self.num_bases, dtype=dtype, commit=self.options.commit)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        is_init = tensordict.get(self.is_init_key, None)
        state = tensordict.get(self.state_key, None)
        if is_init is None or state is None or any(name not in state.keys() for name in self.rule.state_keys):
            missing = self.is_init_key if is_init is None else self.state_key
            raise KeyError(
                f"MultiCALFModule: {missing!r} not found in the input tensordict. Add "
                "InitTracker() and policy.make_tensordict_primer() to the env, e.g. "
                "env.append_transform(Compose(InitTracker(), policy.make_tensordict_primer()))."
            )
        action_base, value_base, action_alt, value_alt = self.branches(tensordict, batch_shape=is_init.shape[:-1])
        value_at_alt = self.values_at(tensordict, action_alt) if self._at_alt else None
        in_goal = self.rule.goal_flag(tensordict, self.goal_key, is_init)
        observation = tensordict.get(self.observation_key, None) if self.rule.keys_by_observation else None
        action, diagnostics, next_state = self.rule(
            action_base,
            action_alt,
            value_base,
            value_alt,
            is_init,
            state,
            value_base_at_alt=value_at_alt,
            in_goal=in_goal,
            observation=observation,
        )
        tensordict.set(self.action_key, action)
        for name, value in diagnostics.items():
            state.set(name, value)
        tensordict.set(("next", self.state_key), next_state)
        return tensordict

    def branches(
        self, tensordict: TensorDictBase, *, batch_shape: torch.Size
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Runs every branch (the bases in order, then the alternative) and checks their outputs.

        Returns ``(action_base, value_base, action_alt, value_alt)``: for one candidate the base's are
        ``[*batch, *A]`` and ``[*batch, 1]``, for K candidates stacked as ``[*batch, K, *A]`` and ``[*batch, K]``.
        """
        proposals = [branch(tensordict) for branch in self._bases]
        action_alt, value_alt = self._alt(tensordict)
        action_base, value_base = self.rule.stack_candidates(
            batch_shape, proposals, action_alt, value_alt, names=self._names
        )
        return action_base, value_base, action_alt, value_alt

    def values_at(self, tensordict: TensorDictBase, action: torch.Tensor) -> torch.Tensor:
        """Each base critic at ``action`` (``[*batch, K]``): what the ``"same_critic"`` comparator compares."""
        return self.rule.values_at(self._at_alt, tensordict, action)

    def extra_repr(self) -> str:
        return f"state_key={self.state_key!r}"
