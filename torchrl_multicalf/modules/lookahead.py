r"""Acting with whichever of two policies a critic values higher, step by step (no guarantee; for studies)."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey, unravel_key

from torchrl_multicalf.modules.branch import TensorDictBranch, check_module
from torchrl_multicalf.modules.simulator_critic import SimulatorCritic

__all__ = ["LookaheadSelector"]


class LookaheadSelector(TensorDictModuleBase):
    r"""At every step, acts with the base or the alternative policy, whichever its critic values higher.

    .. math::

        a_t = \begin{cases} \pi_b(s_t) & \text{if } \hat V_b(s_t) > \hat V_a(s_t), \\
                            \pi_a(s_t) & \text{otherwise (ties and non-finite values included).} \end{cases}

    With two :class:`~torchrl_multicalf.modules.simulator_critic.SimulatorCritic` (:meth:`simulated`) it is
    the lookahead of issue #28: act with the policy whose simulated H-step return from the current state is the
    higher. It is a study tool, not a Multi-CALF mode: nothing bounds how often the base acts, so it keeps no
    goal-reaching guarantee, and it keeps no state (each step is decided afresh).

    Each branch (actor, then critic) runs on its own selection of the input, as in
    :class:`~torchrl_multicalf.MultiCALFModule`. Writes ``action_key`` and, under ``diagnostics_key``,
    ``use_base`` (bool), ``nonfinite`` (a value was NaN or infinite, so the alternative acted),
    ``value_base`` and ``value_alt``, each ``[*batch, 1]``.

    Args:
        base_actor (TensorDictModuleBase): the base policy, writing ``action_key``.
        base_value (TensorDictModuleBase): its critic (one out_key, shape ``[*batch, 1]``).
        alt_actor (TensorDictModuleBase): the alternative policy.
        alt_value (TensorDictModuleBase): its critic.

    Keyword Args:
        action_key (NestedKey): both actors' action and the output. Defaults to ``"action"``.
        diagnostics_key (NestedKey): where the diagnostics go. Defaults to ``"lookahead"``.

    Examples:
        >>> from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv
        >>> selector = LookaheadSelector(
        ...     ConstantActor([1.0]), LinearValue([1.0, 0.0], bias=-1.5),  # base: worth t - 1.5
        ...     ConstantActor([-1.0]), LinearValue([0.0, 0.0]),            # alternative: worth 0
        ... )
        >>> ro = MockEnv([4]).rollout(4, selector)
        >>> ro["lookahead", "use_base"].flatten().tolist()
        [False, False, True, True]
        >>> ro["action"].flatten().tolist()
        [-1.0, -1.0, 1.0, 1.0]
    """

    def __init__(
        self,
        base_actor: TensorDictModuleBase,
        base_value: TensorDictModuleBase,
        alt_actor: TensorDictModuleBase,
        alt_value: TensorDictModuleBase,
        *,
        action_key: NestedKey = "action",
        diagnostics_key: NestedKey = "lookahead",
    ) -> None:
        super().__init__()
        for module, name in (
            (base_actor, "base_actor"),
            (base_value, "base_value"),
            (alt_actor, "alt_actor"),
            (alt_value, "alt_value"),
        ):
            check_module(module, name)
        self.base_actor, self.base_value = base_actor, base_value
        self.alt_actor, self.alt_value = alt_actor, alt_value
        self.action_key = unravel_key(action_key)
        self.diagnostics_key = diagnostics_key
        self._base = TensorDictBranch("base", base_actor, base_value, action_key=action_key)
        self._alt = TensorDictBranch("alt", alt_actor, alt_value, action_key=action_key)
        self.in_keys = list(dict.fromkeys([*self._base.in_keys, *self._alt.in_keys]))
        self.out_keys = [
            self.action_key,
            *[self._key(name) for name in ("use_base", "nonfinite", "value_base", "value_alt")],
        ]

    def _key(self, name: str) -> NestedKey:
        return unravel_key((self.diagnostics_key, name))

    @classmethod
    def simulated(
        cls,
        base_actor: TensorDictModuleBase,
        alt_actor: TensorDictModuleBase,
        env_name: str,
        *,
        horizon: int,
        action_key: NestedKey = "action",
        diagnostics_key: NestedKey = "lookahead",
        **critic_options: Any,
    ) -> LookaheadSelector:
        """The lookahead: both policies valued by a
        :class:`~torchrl_multicalf.modules.simulator_critic.SimulatorCritic` of ``horizon`` steps on ``env_name``
        (``critic_options``: ``gamma``, ``gym_kwargs``, ``max_episode_steps``, ..., the same for both; the env needs
        ``make_gym_env(..., simulator_state=True)``).

        Examples:
            >>> from torchrl.envs import ExplorationType, set_exploration_type
            >>> from torchrl_multicalf.agents.loaders import load_ppo, load_td3
            >>> from torchrl_multicalf.envs import make_gym_env
            >>> (td3, _), (ppo, _) = load_td3("checkpoints/hopper-v5/td3.pt"), load_ppo("checkpoints/hopper-v5/ppo.pt")
            >>> selector = LookaheadSelector.simulated(td3, ppo, "Hopper-v5", horizon=5, gamma=1.0)
            >>> env = make_gym_env("Hopper-v5", num_envs=2, seed=0, simulator_state=True)
            >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
            ...     ro = env.rollout(3, selector)
            >>> base_higher = ro["lookahead", "value_base"] > ro["lookahead", "value_alt"]
            >>> bool((ro["lookahead", "use_base"] == base_higher).all())
            True
        """
        critics = [
            SimulatorCritic(actor, env_name, horizon=horizon, action_key=action_key, **critic_options)
            for actor in (base_actor, alt_actor)
        ]
        return cls(
            base_actor, critics[0], alt_actor, critics[1], action_key=action_key, diagnostics_key=diagnostics_key
        )

    def _check(self, value: torch.Tensor, name: str, batch: torch.Size) -> None:
        if value.shape != (*batch, 1):
            raise ValueError(f"{name} must have shape [*batch, 1] = {[*batch, 1]}; got {list(value.shape)}.")

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        batch = tensordict.batch_size
        action_base, value_base = self._base(tensordict)
        action_alt, value_alt = self._alt(tensordict)
        self._check(value_base, "base_value's value", batch)
        self._check(value_alt, "alt_value's value", batch)
        if action_base.shape != action_alt.shape:
            raise ValueError(
                f"the base and alternative actions must have one shape; got {list(action_base.shape)} and "
                f"{list(action_alt.shape)}."
            )
        nonfinite = ~(torch.isfinite(value_base) & torch.isfinite(value_alt))
        use_base = (value_base > value_alt) & ~nonfinite
        mask = use_base.reshape(*batch, *([1] * (action_base.dim() - len(batch))))
        tensordict.set(self.action_key, torch.where(mask, action_base, action_alt))
        tensordict.set(self._key("use_base"), use_base)
        tensordict.set(self._key("nonfinite"), nonfinite)
        tensordict.set(self._key("value_base"), value_base)
        tensordict.set(self._key("value_alt"), value_alt)
        return tensordict
