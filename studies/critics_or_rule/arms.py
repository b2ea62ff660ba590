"""The critics-or-rule study on Hopper (``docs/results/critics_or_rule.md``): its pairs, arms and statistics.

The registration on that page fixes everything here; :data:`PAIRS` and :data:`ARMS` are its tables and must not
change after a run. ``studies/critics_or_rule/run.py`` runs the arms and writes the page's tables.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents.loaders import load_agent
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.episode_index import EpisodeIndex
from torchrl_multicalf.evaluation.episodes import first_episode_falls, first_episode_mask, first_episode_stats
from torchrl_multicalf.evaluation.pair_map import MEANINGFUL_FRACTION, meaningful_margin, verdict
from torchrl_multicalf.evaluation.stats import bootstrap_ci, paired_sign_flip_test
from torchrl_multicalf.functional import multicalf_select, safe_reference
from torchrl_multicalf.modules.lookahead import LookaheadSelector
from torchrl_multicalf.modules.simulator_critic import SimulatorCritic

__all__ = [
    "ARMS",
    "DIAGNOSIS_HORIZON",
    "PAIRS",
    "Arm",
    "arm_result",
    "compare",
    "critic_diagnosis",
    "learned_comparison",
    "run_arm",
    "run_diagnosis",
    "simulator_policy",
]

LADDER = Path("checkpoints/hopper-v5/ladder")
#: The registered pairs, ``(group, TD3 base, PPO alternative)`` in the page's order: three stable, three falling.
PAIRS: tuple[tuple[str, str, str], ...] = (
    ("stable", "td3_s1_00525000", "ppo_s2_00501760"),
    ("stable", "td3_s1_00450000", "ppo_s2_00800768"),
    ("stable", "td3_s1_00425000", "ppo_s2_00401408"),
    ("falling", "td3_s1_00375000", "ppo_s2_00200704"),
    ("falling", "td3_s2_00300000", "ppo_s1_00501760"),
    ("falling", "td3_s2_00400000", "ppo_s1_00301056"),
)
ENV = "Hopper-v5"
NUM_ENVS = 30
ENV_SEED = 3
CONFIRM_SEED, CONFIRM_EPISODES = 4, 100
MAX_STEPS = 1000
#: The paper's setting (``when_it_pays.md``).
P_RELAX, DECAY, NU = 0.8, 0.99, 0.01


@dataclass(frozen=True)
class Arm:
    """One registered arm: ``kind`` is ``"base"``, ``"alt"``, ``"multicalf"``, ``"simulator"`` or ``"lookahead"``."""

    name: str
    kind: str
    budget: float | None = None
    commit: int = 1
    horizon: int | None = None

    def relax(self) -> GeometricRelax:
        if self.budget is not None:
            return GeometricRelax.for_total(self.budget, p_relax=P_RELAX)
        return GeometricRelax(p_relax=P_RELAX, decay=DECAY)


#: The registered arms (the oracle is computed from the first two).
ARMS: tuple[Arm, ...] = (
    Arm("TD3", "base"),
    Arm("PPO", "alt"),
    Arm("Multi-CALF (paper)", "multicalf"),
    Arm("budget 250", "multicalf", budget=250),
    Arm("budget 500", "multicalf", budget=500),
    Arm("budget 950", "multicalf", budget=950),
    Arm("commit=10", "multicalf", commit=10),
    Arm("commit=50", "multicalf", commit=50),
    Arm("simulator critics H=20", "simulator", horizon=20),
    Arm("simulator critics H=100", "simulator", horizon=100),
    Arm("lookahead H=20", "lookahead", horizon=20),
    Arm("lookahead H=100", "lookahead", horizon=100),
)


def _policy(arm: Arm, base, alt, max_steps: int = MAX_STEPS) -> Any:
    if arm.kind == "base":
        return base[0]
    if arm.kind == "alt":
        return alt[0]
    if arm.kind == "multicalf":
        return MultiCALFModule(
            *base,
            *alt,
            relax=arm.relax(),
            nu=NU,
            improvement="relative",
            monotone_guard=False,
            generator=torch.Generator().manual_seed(0),
            commit=arm.commit,
        )
    if arm.kind in ("simulator", "lookahead"):
        return simulator_policy(arm, base, alt, max_steps)
    raise ValueError(f"arm {arm.name!r}: unknown kind {arm.kind!r}.")


def _simulator_critic(actor, horizon: int, max_steps: int = MAX_STEPS, **kwargs: Any) -> SimulatorCritic:
    """The registered simulator critic: the undiscounted ``horizon``-step return of ``actor``, no learned critic at the
    horizon, cut at the env's time limit, simulated for the first episode of each sub-env only."""
    return SimulatorCritic(
        actor,
        ENV,
        horizon=horizon,
        gamma=1.0,
        max_episode_steps=max_steps,
        first_episode_key="episode_index",
        **kwargs,
    )


def simulator_policy(arm: Arm, base, alt, max_steps: int = MAX_STEPS) -> Any:
    """Arms 10-13: Multi-CALF at the paper's setting with simulator critics for both policies, or the lookahead
    selector; both value each policy by a
    :class:`~torchrl_multicalf.modules.simulator_critic.SimulatorCritic` of ``arm.horizon`` steps (undiscounted, no
    learned critic at the horizon, cut at the env's time limit, first episodes only)."""
    if arm.horizon is None:
        raise ValueError(f"arm {arm.name!r} needs a horizon.")
    base_critic = _simulator_critic(base[0], arm.horizon, max_steps)
    alt_critic = _simulator_critic(alt[0], arm.horizon, max_steps)
    if arm.kind == "lookahead":
        return LookaheadSelector(base[0], base_critic, alt[0], alt_critic)
    return MultiCALFModule(
        base[0],
        base_critic,
        alt[0],
        alt_critic,
        relax=arm.relax(),
        nu=NU,
        improvement="relative",
        monotone_guard=False,
        generator=torch.Generator().manual_seed(0),
        commit=arm.commit,
    )


def run_arm(
    arm: Arm,
    td3: str,
    ppo: str,
    *,
    num_envs: int = NUM_ENVS,
    seed: int = ENV_SEED,
    build: Callable[..., Any] | None = None,
    root: Path = Path("."),
    max_steps: int = MAX_STEPS,
) -> dict[str, Any]:
    """One arm on one pair: per-episode returns, lengths, falls and base actions (first episodes only).

    ``build(arm, base, alt) -> (policy, extra_transforms, make_gym_env kwargs)`` builds the simulator arms.
    """
    base = load_agent(root / LADDER / f"{td3}.pt", reduce="min", env_id=ENV)
    alt = load_agent(root / LADDER / f"{ppo}.pt", env_id=ENV)
    if build is None:
        policy = _policy(arm, base, alt, max_steps)
        extra = [policy.make_tensordict_primer()] if isinstance(policy, MultiCALFModule) else []
        env_kwargs: dict[str, Any] = {}
        if arm.kind in ("simulator", "lookahead"):
            extra.append(EpisodeIndex())
            env_kwargs["simulator_state"] = True
    else:
        policy, extra, env_kwargs = build(arm, base, alt)
    env = make_gym_env(
        ENV, num_envs=num_envs, max_episode_steps=max_steps, seed=seed, extra_transforms=extra, **env_kwargs
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(max_steps, policy, break_when_any_done=False)
    env.close()
    returns, lengths, finished = first_episode_stats(rollout)
    out: dict[str, Any] = {
        "arm": arm.name,
        "td3": td3,
        "ppo": ppo,
        "returns": returns.reshape(-1).tolist(),
        "lengths": lengths.reshape(-1).tolist(),
        "falls": first_episode_falls(rollout).reshape(-1).tolist(),
        "unfinished": int((~finished).sum()),
    }
    if arm.kind in ("multicalf", "simulator", "lookahead"):
        mask = first_episode_mask(rollout.get(("next", "done")))
        key = "lookahead" if arm.kind == "lookahead" else "multicalf"
        use = rollout.get((key, "use_base")) & mask
        out["base_actions"] = use.sum((-2, -1)).reshape(-1).tolist()
        if arm.kind != "lookahead":
            out["budget"] = arm.relax().total() * arm.commit
    return out


#: H = 100, the horizon of the registered critic diagnosis.
DIAGNOSIS_HORIZON = 100


def learned_comparison(
    value_base: torch.Tensor, value_alt: torch.Tensor, is_init: torch.Tensor, *, nu: float = NU
) -> torch.Tensor:
    """The rule's comparison (base improvement ratio above the alternative's, ``improvement="relative"``) along
    ``[*B, T, 1]`` value sequences, with the rule's own v† (reset to ``V(S_0)`` where ``is_init``, then the nu rule).

    Replayed with :func:`~torchrl_multicalf.functional.multicalf_select` at ``rho = 1``, ``U = 0``, so it is the
    decision the rule would take if the coin always fell.

    Examples:
        >>> t = torch.tensor
        >>> vb = t([[[1.0], [2.0], [2.0]]]); va = t([[[1.0], [1.0], [3.0]]])
        >>> init = t([[[True], [False], [False]]])
        >>> learned_comparison(vb, va, init).flatten().tolist()
        [False, True, False]
    """
    one, zero = torch.ones_like(value_base[..., 0, :]), torch.zeros_like(value_base[..., 0, :])
    v_dagger_base, v_dagger_alt = value_base[..., 0, :], value_alt[..., 0, :]
    out = []
    for t in range(value_base.shape[-2]):
        vb, va, init = value_base[..., t, :], value_alt[..., t, :], is_init[..., t, :]
        v_dagger_base = torch.where(init, safe_reference(vb), v_dagger_base)
        v_dagger_alt = torch.where(init, safe_reference(va), v_dagger_alt)
        better, v_dagger_base, v_dagger_alt = multicalf_select(
            vb, va, v_dagger_base, v_dagger_alt, one, zero, nu=nu, improvement="relative"
        )
        out.append(better)
    return torch.stack(out, -2)


def run_diagnosis(
    td3: str,
    ppo: str,
    *,
    num_envs: int = NUM_ENVS,
    seed: int = ENV_SEED,
    root: Path = Path("."),
    max_steps: int = MAX_STEPS,
    horizon: int = DIAGNOSIS_HORIZON,
) -> dict[str, Any]:
    """The critic diagnosis on one pair: arm 4 (the paper's setting, learned critics) run again with both
    policies' simulator critics (H = :data:`DIAGNOSIS_HORIZON`) evaluated beside it on every state it visits (they
    do not act on the decisions). Returns the per-step values of its first episodes and :func:`critic_diagnosis`.
    """
    base = load_agent(root / LADDER / f"{td3}.pt", reduce="min", env_id=ENV)
    alt = load_agent(root / LADDER / f"{ppo}.pt", env_id=ENV)
    rule = _policy(ARMS[2], base, alt)
    watchers = [
        _simulator_critic(actor, horizon, max_steps, out_key=("diagnosis", name))
        for actor, name in ((base[0], "simulated_base"), (alt[0], "simulated_alt"))
    ]
    policy = TensorDictSequential(*watchers, rule)
    env = make_gym_env(
        ENV,
        num_envs=num_envs,
        max_episode_steps=max_steps,
        seed=seed,
        extra_transforms=[rule.make_tensordict_primer(), EpisodeIndex()],
        simulator_state=True,
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(max_steps, policy, break_when_any_done=False)
    env.close()
    returns, _, _ = first_episode_stats(rollout)
    out = critic_diagnosis(rollout)
    out.update({"td3": td3, "ppo": ppo, "returns": returns.reshape(-1).tolist()})
    return out


def critic_diagnosis(rollout: TensorDictBase, *, nu: float = NU) -> dict[str, Any]:
    """The registered diagnosis from a :func:`run_diagnosis` rollout: on the first-episode states, the fraction of
    steps where :func:`learned_comparison` on the learned values agrees with it on the simulated values, and each
    learned critic's Pearson correlation with its policy's simulated return.

    The replayed learned comparison must reproduce the module's decisions (``use_base`` is it where the coin fell):
    a ``RuntimeError`` says otherwise.
    """
    mask = first_episode_mask(rollout.get(("next", "done")))
    is_init = rollout.get("is_init")
    learned = learned_comparison(
        rollout.get(("multicalf", "value_base")), rollout.get(("multicalf", "value_alt")), is_init, nu=nu
    )
    coin = rollout.get(("multicalf", "uniform")) < rollout.get(("multicalf", "rho"))
    if not torch.equal((learned & coin)[mask], rollout.get(("multicalf", "use_base"))[mask]):
        raise RuntimeError("the replayed comparison does not reproduce Multi-CALF's decisions on the learned values.")
    simulated_base = rollout.get(("diagnosis", "simulated_base"))
    simulated_alt = rollout.get(("diagnosis", "simulated_alt"))
    simulated = learned_comparison(simulated_base, simulated_alt, is_init, nu=nu)

    def pearson(a: torch.Tensor, b: torch.Tensor) -> float:
        return float(torch.corrcoef(torch.stack([a[mask].double(), b[mask].double()]))[0, 1])

    return {
        "steps": int(mask.sum()),
        "agreement": float((learned == simulated)[mask].double().mean()),
        "learned_prefers_base": float(learned[mask].double().mean()),
        "simulated_prefers_base": float(simulated[mask].double().mean()),
        "corr_base": pearson(rollout.get(("multicalf", "value_base")), simulated_base),
        "corr_alt": pearson(rollout.get(("multicalf", "value_alt")), simulated_alt),
    }


def arm_result(result: dict[str, Any]) -> dict[str, Any]:
    """Mean return with its 95% bootstrap CI, fall rate and base actions of one arm's episodes."""
    returns = torch.tensor(result["returns"])
    lo, hi = bootstrap_ci(returns)
    row = {
        "mean": float(returns.mean()),
        "ci": (lo, hi),
        "falls": sum(result["falls"]) / len(result["falls"]),
        "unfinished": result.get("unfinished", 0),
    }
    if "base_actions" in result:
        row["base_actions"] = sum(result["base_actions"]) / len(result["base_actions"])
        row["budget"] = result.get("budget")  # the lookahead has none
    return row


def compare(returns: list[float], better: list[float], *, meaningful: float = MEANINGFUL_FRACTION) -> dict[str, Any]:
    """The paired difference ``returns - better`` with its 95% bootstrap CI, sign-flip p and the verdict.

    The registered verdict (CI and sign-flip test), with the minimum meaningful difference added since
    (:func:`~torchrl_multicalf.evaluation.pair_map.verdict`): a CI wholly inside ``meaningful`` times the better
    component's per-episode standard deviation (``margin``) is "no meaningful difference"; ``meaningful=0`` gives the
    registered rule.

    Examples:
        >>> better = [3000.0 + 10 * (i % 5) for i in range(30)]
        >>> same = compare(better, better)   # the oracle where one component wins every episode
        >>> same["gain"], same["verdict"], round(same["margin"], 3)
        (0.0, 'no meaningful difference', 1.414)
        >>> compare(better, better, meaningful=0.0)["verdict"]
        'inconclusive'
    """
    diff = torch.tensor(returns) - torch.tensor(better)
    lo, hi = bootstrap_ci(diff)
    p = paired_sign_flip_test(torch.tensor(returns), torch.tensor(better))
    margin = meaningful_margin(better, meaningful)
    return {
        "gain": float(diff.mean()),
        "ci": (lo, hi),
        "p": p,
        "verdict": verdict(lo, hi, p, len(returns), margin=margin),
        "margin": margin,
    }
