"""Per-policy rows over the finished episodes, paired differences with their verdict, and the recommendation."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_multicalf.evaluation.paired_comparison import (
    paired_comparison,
    paired_difference,
    recommendation,
    summarize_policy,
)
from torchrl_multicalf.evaluation.stats import bootstrap_ci, paired_sign_flip_test

STATS = {"level": 0.95, "resamples": 200, "seed": 0}
# the base's 4th episode had not ended after 5 steps: its 100.0 is a partial sum
BASE = {
    "returns": [1.0, 2.0, 3.0, 100.0],
    "lengths": [3, 4, 5, 5],
    "falls": [True, True, False, False],
    "finished": [True, True, True, False],
}
MC = {"returns": [2.0, 3.0, 4.0, 5.0], "lengths": [5] * 4, "falls": [False] * 4, "finished": [True] * 4}


def test_unfinished_episodes_are_counted_and_left_out():
    row = summarize_policy("base", BASE, max_episode_steps=5, **STATS)
    lo, hi = bootstrap_ci(torch.tensor([1.0, 2.0, 3.0]), **STATS)
    assert row == {
        "policy": "base",
        "episodes": 3,
        "unfinished": 1,
        "mean_return": 2.0,
        "std_return": 1.0,
        "ci_low": lo,
        "ci_high": hi,
        "mean_length": 4.0,
        "fall_rate": 2 / 3,
        "returns": [1.0, 2.0, 3.0],
    }
    with pytest.raises(ValueError, match=r"no episode of base ended within env.max_episode_steps=5 steps"):
        summarize_policy("base", {**BASE, "finished": [False] * 4}, max_episode_steps=5, **STATS)


def test_a_single_episode_has_no_spread():
    one = {"returns": [7.0], "lengths": [2], "falls": [True]}  # written before the finished flag was kept
    row = summarize_policy("x", one, max_episode_steps=5, **STATS)
    assert (row["episodes"], row["unfinished"], row["std_return"], row["ci_low"], row["ci_high"]) == (1, 0, 0.0, 7, 7)


def test_paired_over_the_pairs_where_both_ended():
    c = paired_comparison(MC, BASE, "base", **STATS)
    diff = torch.tensor([1.0, 1.0, 1.0])
    lo, hi = bootstrap_ci(diff, **STATS)
    assert c == {
        "against": "base",
        "pairs": 3,
        "unfinished_pairs": 1,
        "mean_difference": 1.0,
        "ci_low": lo,
        "ci_high": hi,
        "p_value": paired_sign_flip_test(torch.tensor([2.0, 3.0, 4.0]), torch.tensor([1.0, 2.0, 3.0])),
        "verdict": "too few episodes",  # 3 pairs: no sign-flip test can reach p < 0.05
        "margin": 0.1 * float(torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64).std(unbiased=False)),
        "min_pairs": 6,
        "episodes_to_resolve": 6,  # no spread: the fewest pairs any verdict needs
    }
    assert list(c) == list(paired_comparison(MC, MC, "mc", **STATS))  # the key order results.json keeps


def test_verdict_on_enough_pairs():
    gain = {"returns": [float(i) + 3.0 + 0.1 * (i % 3) for i in range(10)], "finished": [True] * 10}
    other = {"returns": [float(i) for i in range(10)], "finished": [True] * 10}
    c = paired_comparison(gain, other, "other", **STATS)
    assert (c["pairs"], c["verdict"], c["p_value"]) == (10, "pays", 2 / 2**10)
    c = paired_comparison(other, gain, "gain", **STATS)
    assert (c["verdict"], c["mean_difference"]) == ("costs", pytest.approx(-3.09, abs=1e-6))


BEST = {
    "against": "PPO",
    "mean_difference": 12.34,
    "ci_low": 2.0,
    "ci_high": 20.0,
    "p_value": 0.001,
    "pairs": 30,
    "min_pairs": 6,
    "episodes_to_resolve": 12,
}
EXTRA = {"level": 0.95, "base_count_mean": 3.25, "relax_total": 80.0}


@pytest.mark.parametrize(
    ("verdict", "sentence", "tail"),
    [
        ("pays", "combining **pays**: the CI of the gain lies above 0 and the sign-flip test gives p < 0.05", ""),
        (
            "costs",
            "combining **costs**: the CI of the difference lies below 0 and the sign-flip test gives p < 0.05",
            "",
        ),
        (
            "inconclusive",
            "**inconclusive**: the CI of the difference contains 0 or the sign-flip test gives p >= 0.05",
            "; about 12 episodes would resolve the observed spread (env.num_envs=12)",
        ),
        (
            "too few episodes",
            "**too few episodes for a verdict** (n = 30; at least 6 needed for p < 0.05)",
            "; about 12 episodes would resolve the observed spread (env.num_envs=12)",
        ),
    ],
)
def test_recommendation(verdict, sentence, tail):
    assert recommendation({**BEST, "verdict": verdict}, EXTRA) == (
        f"Recommendation: against the better component (PPO), {sentence}: +12.3 per episode, 95% CI [+2.0, +20.0], "
        f"sign-flip p = 0.0010{tail}. It spent 3.2 base actions per episode of a budget of 80.0."
    )


def test_recommendation_when_nothing_resolves_it():
    best = {**BEST, "verdict": "inconclusive", "mean_difference": 0.0, "episodes_to_resolve": None}
    assert recommendation(best, {**EXTRA, "level": 0.9}) == (
        "Recommendation: against the better component (PPO), **inconclusive**: the CI of the difference contains 0 "
        "or the sign-flip test gives p >= 0.1: +0.0 per episode, 90% CI [+2.0, +20.0], sign-flip p = 0.0010; the "
        "mean difference is 0: no number of episodes resolves it. It spent 3.2 base actions per episode of a budget "
        "of 80.0."
    )


def test_paired_difference():
    d = paired_difference(np.full(30, 2.0, dtype=np.float32), np.full(30, 1.0, dtype=np.float32))
    assert (d["mean"], d["ci95"], d["verdict"]) == (1.0, [1.0, 1.0], "pays")
    d = paired_difference([3.0, 5.0, 4.0, 1.0], [1.0, 2.0, 2.0, 2.0])
    assert d["mean"] == 1.5
    assert d["p"] == 0.25
    with pytest.raises(ValueError, match="the paired returns must have one shape"):
        paired_difference(np.zeros(3), np.zeros(4))


def test_no_meaningful_difference():
    # the case: a significant +0.08 per episode on returns of about -330 that spread by about 50
    base = [-330.0 + 50.0 * ((i * 7) % 11 - 5) / 5 for i in range(30)]
    gain = {"returns": [r + 0.08 + 0.001 * (i % 3) for i, r in enumerate(base)], "finished": [True] * 30}
    other = {"returns": base, "finished": [True] * 30}
    c = paired_comparison(gain, other, "base", **STATS)
    assert c["p_value"] < 0.05 and c["ci_low"] > 0  # significant ...
    assert c["verdict"] == "no meaningful difference" and round(c["margin"], 4) == 3.1826  # ... and negligible
    assert paired_comparison(gain, other, "base", **STATS, meaningful=0.0)["verdict"] == "pays"
    extra = {"level": 0.95, "base_count_mean": 0.9, "relax_total": 80.0}
    assert "**no meaningful difference**: the whole CI lies within the minimum meaningful difference (+-3.2" in (
        recommendation(c, extra)
    )
