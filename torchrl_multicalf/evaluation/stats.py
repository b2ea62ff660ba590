"""Statistics for policy comparisons, on :mod:`scipy.stats`: bootstrap and t intervals, exact binomial, paired tests.

Each function takes torch tensors (or anything :func:`numpy.asarray` reads), returns plain floats and
is deterministic given its ``seed``.
"""

from __future__ import annotations

import math
import operator

import numpy as np
import scipy.stats
import torch

__all__ = [
    "bootstrap_ci",
    "clopper_pearson",
    "format_p",
    "mean_ci",
    "min_pairs",
    "paired_sign_flip_test",
    "pairs_to_resolve",
    "published_half_width",
]


def _check_level(level: float) -> None:
    if isinstance(level, bool) or not isinstance(level, (int, float)) or not 0 < level < 1:
        raise ValueError(f"level must be a confidence level in (0, 1), e.g. 0.95; got {level!r}.")


def _as_array(values, name: str) -> np.ndarray:
    if isinstance(values, torch.Tensor):
        values = values.detach().to("cpu", torch.float64).numpy()
    x = np.asarray(values, dtype=np.float64).reshape(-1)
    if x.size == 0:
        raise ValueError(f"{name} must hold at least one value; got none.")
    return x


def bootstrap_ci(
    values: torch.Tensor, *, level: float = 0.95, resamples: int = 10_000, seed: int = 0
) -> tuple[float, float]:
    """Percentile bootstrap confidence interval of the mean (:func:`scipy.stats.bootstrap`).

    Args:
        values (torch.Tensor): one value per episode, shape ``[N]`` (flattened).

    Keyword Args:
        level (float): coverage, in ``(0, 1)``. Defaults to ``0.95``.
        resamples (int): bootstrap resamples. Defaults to ``10_000``.
        seed (int): seed of the resampling generator (the interval is reproducible). Defaults to ``0``.

    With a single value every resample is that value, and so is the interval.

    Examples:
        >>> lo, hi = bootstrap_ci(torch.tensor([1.0, 2.0, 3.0, 4.0]))
        >>> lo < 2.5 < hi
        True
        >>> bootstrap_ci(torch.tensor([5.0, 5.0]))
        (5.0, 5.0)
    """
    x = _as_array(values, "values")
    _check_level(level)
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 1:
        raise ValueError(f"resamples must be a positive int; got {resamples!r}.")
    if x.size == 1:
        return float(x[0]), float(x[0])
    res = scipy.stats.bootstrap(
        (x,),
        np.mean,
        n_resamples=resamples,
        confidence_level=level,
        method="percentile",
        rng=np.random.default_rng(seed),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def published_half_width(returns) -> float:
    r"""The CALF line's published 95% half-width of a mean return: :math:`1.96\,\sigma / \sqrt n`, with the
    population :math:`\sigma` of the float64 returns (``main_results.csv``'s ``ci95``; the one formula the trials,
    the cells and the studies use).

    Examples:
        >>> round(published_half_width([1.0, 2.0, 3.0, 4.0]), 6)   # 1.96 * 1.118034 / 2
        1.095673
    """
    values = np.asarray(returns, dtype=np.float64)
    if values.ndim != 1 or values.size == 0:
        raise ValueError(f"returns must be a non-empty 1-d sequence; got shape {values.shape}.")
    return float(1.96 * values.std() / math.sqrt(values.size))


def mean_ci(values, *, level: float = 0.95) -> tuple[float, float]:
    r"""Student-t confidence interval of the mean: :math:`\bar x \pm t_{n-1}\,s/\sqrt n` (:data:`scipy.stats.t`).

    For a few replicates (e.g. seeds of a sweep) where a bootstrap has too few distinct resamples.

    Args:
        values (sequence of float or torch.Tensor): the replicates, ``n >= 2`` of them.

    Keyword Args:
        level (float): coverage, in ``(0, 1)``. Defaults to ``0.95``.

    Examples:
        >>> lo, hi = mean_ci([1.0, 2.0, 3.0])  # 2 -/+ 4.303 * 1 / sqrt(3)
        >>> round(lo, 4), round(hi, 4)
        (-0.4841, 4.4841)
        >>> mean_ci([7.0, 7.0])
        (7.0, 7.0)
    """
    x = _as_array(values, "values")
    _check_level(level)
    if x.size < 2:
        raise ValueError(f"a confidence interval across replicates needs at least 2 values; got {x.size}.")
    mean, sem = float(x.mean()), float(scipy.stats.sem(x))
    if sem == 0.0:
        return mean, mean
    lo, hi = scipy.stats.t.interval(level, df=x.size - 1, loc=mean, scale=sem)
    return float(lo), float(hi)


def paired_sign_flip_test(
    a: torch.Tensor, b: torch.Tensor, *, resamples: int = 100_000, seed: int = 0, alternative: str = "two-sided"
) -> float:
    """p-value that paired samples ``a`` and ``b`` have the same mean (two-sided, or one-sided with ``alternative``).

    A sign-flip permutation test on the differences ``a - b`` (:func:`scipy.stats.permutation_test`
    with ``permutation_type="samples"``): exact (all ``2**n`` sign patterns) when ``2**n <= resamples``
    (``n <= 16`` pairs by default), Monte Carlo with ``resamples`` patterns otherwise, where the
    p-value is ``(count + 1) / (resamples + 1)`` per side, never 0. No normality assumption, which
    matters for a handful of episode returns.

    Args:
        a (torch.Tensor): one value per pair, shape ``[N]`` (flattened).
        b (torch.Tensor): the paired values, same number.

    Keyword Args:
        resamples (int): sign patterns drawn when the test is not exact. Defaults to ``100_000``.
        seed (int): seed of the Monte Carlo generator. Defaults to ``0``.
        alternative (str): ``"two-sided"``, or ``"greater"`` (H1: the mean of ``a - b`` is above 0) or ``"less"``.
            Defaults to ``"two-sided"``.

    Examples:
        >>> a = torch.tensor([3.0, 4.0, 5.0, 6.0, 7.0]); b = a - 1.0
        >>> paired_sign_flip_test(a, b, alternative="greater"), paired_sign_flip_test(a, b, alternative="less")
        (0.03125, 1.0)
        >>> round(paired_sign_flip_test(a, b), 4)  # all 5 differences positive: 2 / 2**5
        0.0625
        >>> paired_sign_flip_test(a, a)
        1.0
        >>> paired_sign_flip_test(torch.ones(30), torch.zeros(30), resamples=999)  # 2 * (0 + 1) / (999 + 1)
        0.002
    """
    x, y = _as_array(a, "a"), _as_array(b, "b")
    if x.size != y.size:
        raise ValueError(f"a and b must hold the same number of pairs; got {x.size} and {y.size}.")
    if isinstance(resamples, bool) or not isinstance(resamples, int) or resamples < 1:
        raise ValueError(f"resamples must be a positive int; got {resamples!r}.")
    if alternative not in ("two-sided", "greater", "less"):
        raise ValueError(f"alternative must be 'two-sided', 'greater' or 'less'; got {alternative!r}.")
    d = x - y
    if not np.isfinite(d).all():
        raise ValueError("a and b must be finite; got a non-finite difference.")
    if not d.any():
        return 1.0
    res = scipy.stats.permutation_test(
        (d,),
        np.mean,
        permutation_type="samples",
        n_resamples=resamples,
        alternative=alternative,
        rng=np.random.default_rng(seed),
    )
    return float(res.pvalue)


def min_pairs(alpha: float = 0.05) -> int:
    """The fewest pairs for which the exact two-sided sign-flip test can give ``p < alpha``.

    With ``n`` pairs the smallest two-sided p-value is ``2 / 2**n`` (every difference of one sign), so below
    this many pairs no data, however one-sided, is significant: a bootstrap interval that excludes 0 on
    3 or 4 pairs says more than the sample can.

    Args:
        alpha (float): the significance level, in ``(0, 1)``. Defaults to ``0.05``.

    Examples:
        >>> min_pairs(0.05), min_pairs(0.01), min_pairs(0.5)
        (6, 8, 3)
    """
    _check_level(alpha)
    n = 1
    while 2.0 ** (1 - n) >= alpha:
        n += 1
    return n


def pairs_to_resolve(differences, *, alpha: float = 0.05) -> int | None:
    r"""How many pairs would resolve the observed spread: :math:`\lceil (z_{1-\alpha/2}\, s / |\bar d|)^2 \rceil`.

    The sample size at which a normal ``1 - alpha`` interval around the observed mean difference
    :math:`\bar d` (standard deviation :math:`s`) would exclude 0, and at least :func:`min_pairs`. A rough
    planning number, not a guarantee: the next sample's mean and spread will differ.

    Args:
        differences (sequence of float or torch.Tensor): the paired differences observed.

    Keyword Args:
        alpha (float): the significance level. Defaults to ``0.05``.

    Returns:
        The number of pairs, or ``None`` when the mean difference is 0 (no sample size resolves it).

    Examples:
        >>> pairs_to_resolve([10.0, -30.0, 40.0, -12.0])  # mean 2, s = 30.155: (1.96 * 30.155 / 2)**2 = 873.3
        874
        >>> pairs_to_resolve([5.0, 5.0, 5.0]), pairs_to_resolve([1.0, -1.0])
        (6, None)
    """
    d = _as_array(differences, "differences")
    _check_level(alpha)
    mean = float(d.mean())
    if mean == 0.0:
        return None
    s = float(d.std(ddof=1)) if d.size > 1 else 0.0
    z = float(scipy.stats.norm.ppf(1 - alpha / 2))
    return max(min_pairs(alpha), int(np.ceil((z * s / abs(mean)) ** 2)))


def clopper_pearson(successes: int, trials: int, *, level: float = 0.95) -> tuple[float, float]:
    """Exact (Clopper-Pearson) binomial confidence interval (:func:`scipy.stats.binomtest`).

    Args:
        successes (int): number of successes ``k``.
        trials (int): number of trials ``n > 0``, with ``0 <= k <= n``.

    Keyword Args:
        level (float): coverage, in ``(0, 1)``. Defaults to ``0.95``.

    Examples:
        >>> lo, hi = clopper_pearson(50, 100)
        >>> round(lo, 4), round(hi, 4)
        (0.3983, 0.6017)
        >>> clopper_pearson(10, 10)[1]
        1.0
        >>> lo, hi = clopper_pearson(550, 1100)
        >>> round(lo, 4), round(hi, 4)
        (0.47, 0.53)
    """
    try:
        successes, trials = operator.index(successes), operator.index(trials)
    except TypeError:
        raise TypeError(f"successes and trials must be ints; got {successes!r} and {trials!r}.") from None
    if trials <= 0 or not 0 <= successes <= trials:
        raise ValueError(f"need 0 <= successes <= trials and trials > 0; got {successes}/{trials}.")
    _check_level(level)
    ci = scipy.stats.binomtest(successes, trials).proportion_ci(confidence_level=level, method="exact")
    lo, hi = float(ci.low), float(ci.high)
    return (0.0 if successes == 0 else lo), (1.0 if successes == trials else hi)


def format_p(p: float, digits: int = 4) -> str:
    """A p-value for a table: ``digits`` decimals, or ``< 0.0001`` below what they can show (never ``0.0000``).

    Examples:
        >>> format_p(0.04213), format_p(2e-05), format_p(1.0)
        ('0.0421', '< 0.0001', '1.0000')
    """
    floor = 10.0**-digits
    return f"< {floor:.{digits}f}" if p < floor else f"{p:.{digits}f}"
