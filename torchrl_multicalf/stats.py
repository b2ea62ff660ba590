"""Small, dependency-free statistics for policy comparisons: bootstrap intervals, paired tests."""

from __future__ import annotations

import itertools
import math

import torch

__all__ = ["bootstrap_ci", "clopper_pearson", "paired_sign_flip_test"]


def bootstrap_ci(
    values: torch.Tensor, *, level: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean.

    Args:
        values (torch.Tensor): one value per episode, shape ``[N]``.

    Keyword Args:
        level (float): coverage. Defaults to ``0.95``.
        resamples (int): bootstrap resamples. Defaults to ``10_000``.
        seed (int): resampling seed (the interval is reproducible). Defaults to ``0``.

    Examples:
        >>> lo, hi = bootstrap_ci(torch.tensor([1.0, 2.0, 3.0, 4.0]))
        >>> lo < 2.5 < hi
        True
        >>> bootstrap_ci(torch.tensor([5.0, 5.0]))
        (5.0, 5.0)
    """
    x = torch.as_tensor(values, dtype=torch.float64).flatten()
    if x.numel() == 0:
        raise ValueError("values must hold at least one episode; got none.")
    if not 0 < level < 1:
        raise ValueError(f"level must be in (0, 1); got {level!r}.")
    gen = torch.Generator().manual_seed(seed)
    idx = torch.randint(0, x.numel(), (resamples, x.numel()), generator=gen)
    means = x[idx].mean(1)
    alpha = (1 - level) / 2
    lo, hi = torch.quantile(means, torch.tensor([alpha, 1 - alpha], dtype=torch.float64)).tolist()
    return float(lo), float(hi)


def paired_sign_flip_test(a: torch.Tensor, b: torch.Tensor, *, resamples: int = 100_000, seed: int = 0) -> float:
    """Two-sided p-value that paired samples ``a`` and ``b`` have the same mean.

    A sign-flip permutation test on the differences ``a - b``: exact (all ``2**n`` sign patterns)
    for ``n <= 16`` pairs, Monte Carlo with ``resamples`` patterns otherwise. No normality
    assumption, which matters for a handful of episode returns.

    Examples:
        >>> a = torch.tensor([3.0, 4.0, 5.0, 6.0, 7.0]); b = a - 1.0
        >>> round(paired_sign_flip_test(a, b), 4)  # all 5 differences positive: 2 / 2**5
        0.0625
        >>> paired_sign_flip_test(a, a)
        1.0
    """
    d = torch.as_tensor(a, dtype=torch.float64).flatten() - torch.as_tensor(b, dtype=torch.float64).flatten()
    n = d.numel()
    if n == 0:
        raise ValueError("a and b must hold at least one pair; got none.")
    observed = abs(float(d.mean()))
    if observed == 0.0:
        return 1.0
    if n <= 16:
        signs = torch.tensor(list(itertools.product([1.0, -1.0], repeat=n)), dtype=torch.float64)
    else:
        gen = torch.Generator().manual_seed(seed)
        signs = torch.randint(0, 2, (resamples, n), generator=gen).to(torch.float64) * 2 - 1
    stats = (signs * d).mean(1).abs()
    return float((stats >= observed - 1e-12).to(torch.float64).mean())


def clopper_pearson(successes: int, trials: int, *, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) binomial confidence interval, by bisection on the binomial CDF.

    Examples:
        >>> lo, hi = clopper_pearson(50, 100)
        >>> round(lo, 4), round(hi, 4)
        (0.3983, 0.6017)
        >>> clopper_pearson(10, 10)[1]
        1.0
    """
    if trials <= 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials > 0; got {successes}/{trials}.")
    alpha = 1 - level

    def cdf(k: int, p: float) -> float:  # P(X <= k)
        return math.fsum(math.comb(trials, i) * p**i * (1 - p) ** (trials - i) for i in range(k + 1))

    def solve(f, target: float, increasing: bool) -> float:
        lo, hi = 0.0, 1.0
        for _ in range(60):
            mid = (lo + hi) / 2
            if (f(mid) < target) == increasing:
                lo = mid
            else:
                hi = mid
        return (lo + hi) / 2

    # lower: P(X >= k | p) = alpha/2 (increasing in p); upper: P(X <= k | p) = alpha/2 (decreasing)
    lower = 0.0 if successes == 0 else solve(lambda p: 1 - cdf(successes - 1, p), alpha / 2, True)
    upper = 1.0 if successes == trials else solve(lambda p: cdf(successes, p), alpha / 2, False)
    return lower, upper
