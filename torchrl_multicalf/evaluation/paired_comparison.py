"""Multi-CALF against each component on the same episodes: per-policy rows, paired differences, the verdict.

``scripts/evaluate.py`` runs every policy on a batched env seeded identically, so episode ``i`` starts from the
same state for all of them; :func:`paired_comparison` pairs the episodes by index. Only episodes that ended within
the rollout count (:func:`~torchrl_multicalf.evaluation.episodes.finished_mask`): an unfinished one's return is
a partial sum. :func:`recommendation` says the verdict against the better component in a sentence.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch

from torchrl_multicalf.evaluation.episodes import finished_mask
from torchrl_multicalf.evaluation.pair_map import MEANINGFUL_FRACTION, meaningful_margin, verdict
from torchrl_multicalf.evaluation.stats import (
    bootstrap_ci,
    format_p,
    min_pairs,
    paired_sign_flip_test,
    pairs_to_resolve,
)

__all__ = ["paired_comparison", "paired_difference", "recommendation", "summarize_policy"]

Episodes = Mapping[str, Sequence[Any]]


def summarize_policy(
    name: str,
    episodes: Episodes,
    *,
    max_episode_steps: int,
    level: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
) -> dict[str, Any]:
    """One table row over the episodes that ended within the rollout; ``unfinished`` counts the others.

    Args:
        name (str): the policy's name in the table.
        episodes (dict): per-episode ``returns``, ``lengths``, ``falls`` and ``finished``
            (:func:`~torchrl_multicalf.evaluation.episodes.episode_results`).

    Keyword Args:
        max_episode_steps (int): the rollout's length (named in the error).
        level (float): the bootstrap CI's level. Defaults to ``0.95``.
        resamples (int): bootstrap resamples. Defaults to ``10_000``.
        seed (int): the bootstrap's seed. Defaults to ``0``.
        meaningful (float): the minimum meaningful difference as a fraction of the component's per-episode standard
            deviation (:func:`~torchrl_multicalf.evaluation.pair_map.meaningful_margin`; ``margin`` in the result).
            Defaults to ``0.1``; ``0`` counts every significant difference.

    Returns:
        ``policy``, ``episodes``, ``unfinished``, ``mean_return``, ``std_return``, the bootstrap CI of the mean
        (``ci_low``, ``ci_high``), ``mean_length``, ``fall_rate`` and the ``returns`` counted.

    Raises:
        ValueError: no episode ended within the rollout.

    Examples:
        >>> episodes = {"returns": [1.0, 2.0, 3.0, 100.0], "lengths": [3, 4, 5, 5],
        ...             "falls": [True, True, False, False], "finished": [True, True, True, False]}
        >>> row = summarize_policy("base", episodes, max_episode_steps=5, resamples=200)
        >>> row["episodes"], row["unfinished"], row["mean_return"], row["mean_length"], row["returns"]
        (3, 1, 2.0, 4.0, [1.0, 2.0, 3.0])
    """
    done = finished_mask(episodes)
    if not done.any():
        raise ValueError(
            f"no episode of {name} ended within env.max_episode_steps={max_episode_steps} steps: there is "
            "no return to average; raise env.max_episode_steps."
        )
    returns = torch.tensor(episodes["returns"])[done]
    lo, hi = bootstrap_ci(returns, level=level, resamples=resamples, seed=seed)
    return {
        "policy": name,
        "episodes": int(returns.numel()),
        "unfinished": int((~done).sum()),
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()) if returns.numel() > 1 else 0.0,
        "ci_low": lo,
        "ci_high": hi,
        "mean_length": float(torch.tensor(episodes["lengths"], dtype=torch.float64)[done].mean()),
        "fall_rate": float(torch.tensor(episodes["falls"], dtype=torch.float64)[done].mean()),
        **(
            {"goal_rate": float(torch.tensor(episodes["goal"], dtype=torch.float64)[done].mean())}
            if "goal" in episodes
            else {}
        ),
        "returns": [float(r) for r in returns],
    }


def paired_comparison(
    mc: Episodes,
    other: Episodes,
    against: str,
    *,
    level: float = 0.95,
    resamples: int = 10_000,
    seed: int = 0,
    meaningful: float = MEANINGFUL_FRACTION,
) -> dict[str, Any]:
    """Multi-CALF minus one component, paired by episode over the pairs where both episodes ended.

    The mean difference, its bootstrap CI, the sign-flip p-value and the
    :func:`~torchrl_multicalf.evaluation.pair_map.verdict` (``unfinished_pairs`` counts the pairs left out), with
    the fewest pairs any verdict needs (``min_pairs``) and how many would resolve the observed spread
    (``episodes_to_resolve``).

    Args:
        mc (dict): Multi-CALF's episodes (per-episode lists, as for :func:`summarize_policy`).
        other (dict): the component's episodes, from the same initial states.
        against (str): the component's name.

    Keyword Args:
        level (float): the CI's level; the test's significance level is ``1 - level``. Defaults to ``0.95``.
        resamples (int): bootstrap resamples. Defaults to ``10_000``.
        seed (int): the bootstrap's seed. Defaults to ``0``.

    Examples:
        >>> mc = {"returns": [2.0, 3.0, 4.0, 5.0], "finished": [True] * 4}
        >>> other = {"returns": [1.0, 2.0, 3.0, 100.0], "finished": [True, True, True, False]}
        >>> c = paired_comparison(mc, other, "base", resamples=200)
        >>> c["pairs"], c["unfinished_pairs"], c["mean_difference"], c["verdict"], c["min_pairs"]
        (3, 1, 1.0, 'too few episodes', 6)
    """
    both = finished_mask(mc) & finished_mask(other)
    mc_returns, other_returns = torch.tensor(mc["returns"])[both], torch.tensor(other["returns"])[both]
    diff = mc_returns - other_returns
    lo, hi = bootstrap_ci(diff, level=level, resamples=resamples, seed=seed)
    p_value = paired_sign_flip_test(mc_returns, other_returns)
    alpha = 1 - level
    margin = meaningful_margin(other_returns.numpy(), meaningful)
    return {
        "against": against,
        "pairs": int(diff.numel()),
        "unfinished_pairs": int((~both).sum()),
        "mean_difference": float(diff.mean()),
        "ci_low": lo,
        "ci_high": hi,
        "p_value": p_value,
        "verdict": verdict(lo, hi, p_value, int(diff.numel()), alpha=alpha, margin=margin),
        "margin": margin,
        "min_pairs": min_pairs(alpha),
        "episodes_to_resolve": pairs_to_resolve(diff, alpha=alpha),
    }


def paired_difference(
    combined: Sequence[float] | np.ndarray,
    component: Sequence[float] | np.ndarray,
    *,
    meaningful: float = MEANINGFUL_FRACTION,
) -> dict[str, Any]:
    """Trial-by-trial ``combined - component``: mean, bootstrap 95% CI, sign-flip p and the verdict.

    Bootstrap: 10,000 percentile resamples, seed 0; sign flips: 100,000 patterns, seed 0;
    :func:`~torchrl_multicalf.evaluation.pair_map.verdict` at alpha 0.05 with the minimum meaningful difference
    ``meaningful`` times the component's per-trial standard deviation (``margin``; default 0.1, ``0`` for none).
    The control cells and the K-policies study compare this way; :func:`paired_comparison` is the evaluation's
    version over episode dicts.

    Examples:
        >>> d = paired_difference(np.arange(30, dtype=np.float32) + 1.0, np.zeros(30, dtype=np.float32))
        >>> d["mean"], d["verdict"]
        (15.5, 'pays')
    """
    a = torch.as_tensor(np.asarray(combined, dtype=np.float64))
    b = torch.as_tensor(np.asarray(component, dtype=np.float64))
    if a.shape != b.shape:
        raise ValueError(f"the paired returns must have one shape; got {tuple(a.shape)} and {tuple(b.shape)}.")
    diff = a - b
    lo, hi = bootstrap_ci(diff, resamples=10_000, seed=0)
    p = paired_sign_flip_test(a, b, resamples=100_000, seed=0)
    margin = meaningful_margin(b.numpy(), meaningful)
    return {
        "mean": float(diff.mean()),
        "ci95": [lo, hi],
        "p": p,
        "verdict": verdict(lo, hi, p, int(diff.numel()), margin=margin),
        "margin": margin,
    }


def recommendation(best: Mapping[str, Any], extra: Mapping[str, Any]) -> str:
    """The verdict against the better component as a sentence: CI and sign-flip test, and the sample it needs.

    Args:
        best (dict): the comparison against the better component (:func:`paired_comparison`).
        extra (dict): ``level``, ``base_count_mean`` and ``relax_total`` of the run.

    Examples:
        >>> best = {"against": "TD3", "verdict": "too few episodes", "mean_difference": -20.0, "ci_low": -35.0,
        ...         "ci_high": -6.0, "p_value": 0.125, "pairs": 4, "min_pairs": 6, "episodes_to_resolve": 9}
        >>> print(recommendation(best, {"level": 0.95, "base_count_mean": 2.0, "relax_total": 80.0}))
        Recommendation: against the better component (TD3), **too few episodes for a verdict** (n = 4; at least 6 \
needed for p < 0.05): -20.0 per episode, 95% CI [-35.0, -6.0], sign-flip p = 0.1250; about 9 episodes would \
resolve the observed spread (env.num_envs=9). It spent 2.0 base actions per episode of a budget of 80.0.
    """
    alpha = f"{1 - extra['level']:.2g}"
    sentence = {
        "pays": f"combining **pays**: the CI of the gain lies above 0 and the sign-flip test gives p < {alpha}",
        "costs": (
            f"combining **costs**: the CI of the difference lies below 0 and the sign-flip test gives p < {alpha}"
        ),
        "inconclusive": (
            f"**inconclusive**: the CI of the difference contains 0 or the sign-flip test gives p >= {alpha}"
        ),
        "no meaningful difference": (
            "**no meaningful difference**: the whole CI lies within the minimum meaningful difference "
            f"(+-{best.get('margin', 0.0):.1f} per episode); either policy will do"
        ),
        "too few episodes": f"**too few episodes for a verdict** (n = {best['pairs']}; at least {best['min_pairs']} "
        f"needed for p < {alpha})",
    }[best["verdict"]]
    text = (
        f"Recommendation: against the better component ({best['against']}), {sentence}: "
        f"{best['mean_difference']:+.1f} per episode, {round(100 * extra['level'])}% CI "
        f"[{best['ci_low']:+.1f}, {best['ci_high']:+.1f}], sign-flip p = {format_p(best['p_value'])}"
    )
    if best["verdict"] in ("inconclusive", "too few episodes"):
        needed = best.get("episodes_to_resolve")
        text += (
            f"; about {needed} episodes would resolve the observed spread (env.num_envs={needed})"
            if needed is not None
            else "; the mean difference is 0: no number of episodes resolves it"
        )
    return (
        f"{text}. It spent {extra['base_count_mean']:.1f} base actions per episode of a budget of "
        f"{extra['relax_total']:.1f}."
    )
