"""The critics-or-rule study on Hopper (``docs/results/critics_or_rule.md``): its pairs, arms and statistics.

The registration on that page fixes everything here; :data:`PAIRS` and :data:`ARMS` are its tables and must not
change after a run. ``scripts/critics_or_rule.py`` runs the arms and writes the page's tables.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents.loaders import load_agent
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.experiments.evaluation import first_episode_falls, first_episode_mask, first_episode_stats
from torchrl_multicalf.experiments.pair_map import verdict
from torchrl_multicalf.experiments.stats import bootstrap_ci, paired_sign_flip_test

__all__ = ["ARMS", "PAIRS", "Arm", "arm_result", "compare", "run_arm"]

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
            return GeometricRelax.for_budget(self.budget, p_relax=P_RELAX)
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


def _policy(arm: Arm, base, alt) -> Any:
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
    raise ValueError(f"arm {arm.name!r}: kind {arm.kind!r} needs the simulator (not built by _policy).")


def run_arm(
    arm: Arm,
    td3: str,
    ppo: str,
    *,
    num_envs: int = NUM_ENVS,
    seed: int = ENV_SEED,
    build: Callable[..., Any] | None = None,
    root: Path = Path("."),
) -> dict[str, Any]:
    """One arm on one pair: per-episode returns, lengths, falls and base actions (first episodes only).

    ``build(arm, base, alt) -> (policy, extra_transforms, make_gym_env kwargs)`` builds the simulator arms.
    """
    base = load_agent(root / LADDER / f"{td3}.pt", reduce="min", env_id=ENV)
    alt = load_agent(root / LADDER / f"{ppo}.pt", env_id=ENV)
    if build is None:
        policy = _policy(arm, base, alt)
        extra = [policy.make_tensordict_primer()] if arm.kind == "multicalf" else []
        env_kwargs: dict[str, Any] = {}
    else:
        policy, extra, env_kwargs = build(arm, base, alt)
    env = make_gym_env(
        ENV, num_envs=num_envs, max_episode_steps=MAX_STEPS, seed=seed, extra_transforms=extra, **env_kwargs
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(MAX_STEPS, policy, break_when_any_done=False)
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
    if arm.kind == "multicalf":
        mask = first_episode_mask(rollout.get(("next", "done")))
        use = rollout.get(("multicalf", "use_base")) & mask
        out["base_actions"] = use.sum((-2, -1)).reshape(-1).tolist()
        out["budget"] = arm.relax().total() * arm.commit
    return out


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
        row["budget"] = result["budget"]
    return row


def compare(returns: list[float], better: list[float]) -> dict[str, Any]:
    """The paired difference ``returns - better`` with its 95% bootstrap CI, sign-flip p and the registered verdict."""
    diff = torch.tensor(returns) - torch.tensor(better)
    lo, hi = bootstrap_ci(diff)
    p = paired_sign_flip_test(torch.tensor(returns), torch.tensor(better))
    return {"gain": float(diff.mean()), "ci": (lo, hi), "p": p, "verdict": verdict(lo, hi, p, len(returns))}
