"""Statistics on scipy.stats: exact values, large samples, the +1 correction, brute-force enumeration."""

from __future__ import annotations

import itertools
import math
from fractions import Fraction

import numpy as np
import pytest
import scipy.stats
import torch

from torchrl_multicalf.evaluation.stats import bootstrap_ci, clopper_pearson, mean_ci, paired_sign_flip_test


class TestClopperPearson:
    def test_large_sample(self):
        # the hand-written CDF overflowed past ~1030 trials (math.comb(1100, 550) as a float)
        ci = scipy.stats.binomtest(550, 1100).proportion_ci(confidence_level=0.95, method="exact")
        assert clopper_pearson(550, 1100) == (ci.low, ci.high)
        lo, hi = clopper_pearson(550, 1100)
        assert lo == pytest.approx(1 - hi, rel=1e-12)  # symmetric around 1/2

    @pytest.mark.parametrize("n", [1, 2, 5, 30, 5000])
    def test_no_success(self, n):
        # P(X = 0 | p) = (1 - p)**n = alpha / 2 at the upper bound
        assert clopper_pearson(0, n) == (0.0, pytest.approx(1 - 0.025 ** (1 / n), rel=1e-12))

    @pytest.mark.parametrize("n", [1, 2, 5, 30, 5000])
    def test_all_successes(self, n):
        # P(X = n | p) = p**n = alpha / 2 at the lower bound
        assert clopper_pearson(n, n) == (pytest.approx(0.025 ** (1 / n), rel=1e-12), 1.0)

    def test_one_of_two(self):
        # lower: 1 - (1 - p)**2 = 0.025; upper: 1 - p**2 = 0.025
        lo, hi = clopper_pearson(1, 2)
        assert lo == pytest.approx(1 - math.sqrt(0.975), rel=1e-12)
        assert hi == pytest.approx(math.sqrt(0.975), rel=1e-12)

    def test_level(self):
        # k = n = 1 at 90%: p = 0.05
        assert clopper_pearson(1, 1, level=0.9) == (pytest.approx(0.05, rel=1e-12), 1.0)

    def test_coverage_is_at_least_the_level(self):
        # exact, not sampled: sum of the binomial pmf over the k whose interval covers p
        n = 20
        intervals = [clopper_pearson(k, n) for k in range(n + 1)]
        for p in [i / 200 for i in range(1, 200)]:
            coverage = sum(scipy.stats.binom.pmf(k, n, p) for k, (lo, hi) in enumerate(intervals) if lo <= p <= hi)
            assert coverage >= 0.95 - 1e-12, p

    @pytest.mark.parametrize("k, n", [(-1, 5), (6, 5), (0, 0)])
    def test_invalid_counts(self, k, n):
        with pytest.raises(ValueError, match=rf"need 0 <= successes <= trials and trials > 0; got {k}/{n}\."):
            clopper_pearson(k, n)

    def test_non_int(self):
        with pytest.raises(TypeError, match=r"successes and trials must be ints; got 1.5 and 3\."):
            clopper_pearson(1.5, 3)  # type: ignore[arg-type]

    @pytest.mark.parametrize("level", [0.0, 1.0, 95, float("nan")])
    def test_invalid_level(self, level):
        with pytest.raises(ValueError, match=r"level must be a confidence level in \(0, 1\)"):
            clopper_pearson(1, 2, level=level)


def brute_force_p_value(d: list[float]) -> float:
    """Two-sided sign-flip p-value by enumerating all 2**n patterns, in exact rational arithmetic."""
    d_exact = [Fraction(x) for x in d]
    observed: Fraction = abs(sum(d_exact, Fraction(0)))
    patterns = list(itertools.product([1, -1], repeat=len(d)))
    hits = sum(
        abs(sum((s * x for s, x in zip(signs, d_exact, strict=True)), Fraction(0))) >= observed for signs in patterns
    )
    return hits / len(patterns)


class TestPairedSignFlipTest:
    @pytest.mark.parametrize(
        "d",
        [
            [1.5, -0.25, 2.0, 3.0, -1.0, 0.5],
            [1.0, 1.0, 2.0],  # ties: several patterns reach the observed |sum|
            [-0.5, -0.125, 0.25, -2.0, 0.75, -1.0, 4.0, -0.375],
            [0.0, 0.0, 3.0],  # zero differences flip onto themselves
        ],
    )
    def test_matches_brute_force(self, d):
        b = torch.tensor([10.0] * len(d))
        assert paired_sign_flip_test(b + torch.tensor(d), b) == brute_force_p_value(d)

    def test_hand_derived(self):
        # d = (1, 1, 2): |sum| >= 4 only for (+, +, +) and (-, -, -): 2 / 8
        assert paired_sign_flip_test(torch.tensor([1.0, 1.0, 2.0]), torch.zeros(3)) == 0.25

    def test_monte_carlo_p_value_is_never_zero(self):
        # 30 positive differences: no drawn pattern reaches the observed mean, p = 2 * (0 + 1) / (999 + 1)
        p = paired_sign_flip_test(torch.ones(30), torch.zeros(30), resamples=999)
        assert p == 2 / 1000

    def test_monte_carlo_is_seeded(self):
        gen = torch.Generator().manual_seed(0)
        a, b = torch.randn(20, generator=gen) + 0.4, torch.randn(20, generator=gen)
        p0 = paired_sign_flip_test(a, b, resamples=2000, seed=0)
        assert p0 == paired_sign_flip_test(a, b, resamples=2000, seed=0)
        assert p0 != paired_sign_flip_test(a, b, resamples=2000, seed=1)

    def test_monte_carlo_agrees_with_exact(self):
        # n = 16: exact with the default 100_000 resamples (2**16 patterns), Monte Carlo with 50_000.
        # The Monte Carlo two-sided p has sd <= 2 * sqrt(0.25 / 50_000) = 0.0045; a tolerance of 0.03
        # (6.7 sd) has a false-failure rate below 1e-10
        gen = torch.Generator().manual_seed(3)
        a, b = torch.randn(16, generator=gen) + 0.5, torch.randn(16, generator=gen)
        exact = paired_sign_flip_test(a, b)
        monte_carlo = paired_sign_flip_test(a, b, resamples=50_000, seed=5)
        assert 0.01 < exact < 0.99
        assert monte_carlo != exact
        assert abs(monte_carlo - exact) < 0.03

    def test_equal_samples(self):
        assert paired_sign_flip_test(torch.tensor([3.0, 4.0]), torch.tensor([3.0, 4.0])) == 1.0

    def test_mismatched_lengths(self):
        with pytest.raises(ValueError, match="a and b must hold the same number of pairs; got 3 and 2"):
            paired_sign_flip_test(torch.zeros(3), torch.zeros(2))

    def test_empty(self):
        with pytest.raises(ValueError, match="a must hold at least one value; got none"):
            paired_sign_flip_test(torch.zeros(0), torch.zeros(0))

    def test_non_finite(self):
        with pytest.raises(ValueError, match="a and b must be finite"):
            paired_sign_flip_test(torch.tensor([1.0, math.nan]), torch.zeros(2))


class TestBootstrapCi:
    def test_two_values(self):
        # resampled means of (0, 1) are 0, 1/2, 1 with probabilities 1/4, 1/2, 1/4
        assert bootstrap_ci(torch.tensor([0.0, 1.0])) == (0.0, 1.0)
        assert bootstrap_ci(torch.tensor([0.0, 1.0]), level=0.4) == (0.5, 0.5)

    def test_constant(self):
        assert bootstrap_ci(torch.tensor([5.0, 5.0, 5.0])) == (5.0, 5.0)

    def test_single_value(self):
        assert bootstrap_ci(torch.tensor([2.5])) == (2.5, 2.5)

    def test_seeded(self):
        x = torch.arange(10.0) ** 2
        assert bootstrap_ci(x, resamples=500, seed=0) == bootstrap_ci(x, resamples=500, seed=0)
        assert bootstrap_ci(x, resamples=500, seed=0) != bootstrap_ci(x, resamples=500, seed=1)

    def test_empty(self):
        with pytest.raises(ValueError, match="values must hold at least one value; got none"):
            bootstrap_ci(torch.zeros(0))

    @pytest.mark.parametrize("level", [0.0, 1.0, 1.5])
    def test_invalid_level(self, level):
        with pytest.raises(ValueError, match=r"level must be a confidence level in \(0, 1\)"):
            bootstrap_ci(torch.ones(3), level=level)


class TestMeanCi:
    def test_three_replicates(self):
        # df = 2 has a closed-form quantile: t = (2q - 1) / sqrt(2 q (1 - q)) with q = 0.975
        t = 0.95 / math.sqrt(2 * 0.975 * 0.025)
        lo, hi = mean_ci([1.0, 2.0, 3.0])  # mean 2, s = 1
        assert lo == pytest.approx(2 - t / math.sqrt(3), rel=1e-12)
        assert hi == pytest.approx(2 + t / math.sqrt(3), rel=1e-12)

    def test_identical_replicates(self):
        assert mean_ci(torch.tensor([4.0, 4.0, 4.0])) == (4.0, 4.0)

    def test_one_replicate(self):
        with pytest.raises(ValueError, match="needs at least 2 values; got 1"):
            mean_ci([1.0])


def test_published_half_width_is_the_published_formula():
    from torchrl_multicalf.evaluation.stats import published_half_width

    returns = np.array([-300.0, -360.0, -330.0, -330.0], dtype=np.float32)
    assert published_half_width(returns) == 1.96 * np.std(returns.astype(np.float64)) / 2.0
    with pytest.raises(ValueError, match=r"returns must be a non-empty 1-d sequence; got shape \(0,\)"):
        published_half_width([])
