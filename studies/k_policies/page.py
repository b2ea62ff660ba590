"""The K-candidates study's tables: Hopper returns paired against the best single policy, goal-reaching rates.

``studies/k_policies/run.py`` runs the study (pre-registered in ``docs/results/k_policies.md``) and writes these tables.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import torch

from torchrl_multicalf.evaluation.paired_comparison import paired_difference
from torchrl_multicalf.evaluation.stats import bootstrap_ci, clopper_pearson, format_p

__all__ = ["goal_rates_markdown", "hopper_markdown"]


def _paired(a: Sequence[float], b: Sequence[float]) -> tuple[dict[str, float], str]:
    """:func:`~torchrl_multicalf.evaluation.paired_comparison.paired_difference` in this study's JSON layout, and
    its verdict."""
    d = paired_difference(a, b)
    return {"mean": d["mean"], "ci_low": d["ci95"][0], "ci_high": d["ci95"][1], "p": d["p"]}, d["verdict"]


def _interval(d: Mapping[str, float]) -> str:
    return f"{d['mean']:+.1f} [{d['ci_low']:+.1f}, {d['ci_high']:+.1f}], {format_p(d['p'])}"


def hopper_markdown(
    singles: Mapping[str, Mapping[str, list]],
    runs: Mapping[tuple[str, int], Mapping[str, list]],
    *,
    header: str,
    budget: float,
) -> tuple[str, str, list[dict[str, Any]]]:
    """The Hopper tables: each single policy, then each Multi-CALF run against the best single and against K = 1.

    Args:
        singles: per policy name, ``returns`` and ``falls`` of its episodes.
        runs: per ``(comparator, K)``, ``returns``, ``falls``, ``base_count`` and ``choice_share`` of Multi-CALF.

    Keyword Args:
        header (str): the line above the tables (which files, episodes and setting).
        budget (float): the schedule's expected base actions, for the base-actions column.

    Returns:
        The markdown, the best single policy's name, and one row per run for the JSON file.

    Examples:
        >>> singles = {"a": {"returns": [1.0, 2.0], "falls": [False, True]}}
        >>> singles["b"] = {"returns": [0.0, 0.0], "falls": [True, True]}
        >>> run = {"returns": [2.0, 2.0], "falls": [False] * 2, "base_count": [3, 5], "choice_share": [0.25, 0.75]}
        >>> md, best, rows = hopper_markdown(singles, {("relative", 1): run}, header="h", budget=80.0)
        >>> best, md.splitlines()[4]
        ('a', '| a (best) | 1.5 | [1.0, 2.0] | 50% |')
        >>> md.splitlines()[9]
        '| relative | 1 | 2.0 | 0% | +0.5 [+0.0, +1.0], 1.0000 | too few episodes | - | 4.0 / 80 | 25.0% / 75.0% |'
    """
    best = max(singles, key=lambda k: sum(singles[k]["returns"]))
    lines = [header, "", "| single policy | mean return | 95% CI | falls |", "|---|---|---|---|"]
    for name, r in singles.items():
        ret = torch.tensor(r["returns"], dtype=torch.float64)
        lo, hi = bootstrap_ci(ret, level=0.95, resamples=10_000, seed=0)
        falls = sum(r["falls"]) / len(r["falls"])
        label = f"{name} (best)" if name == best else name
        lines.append(f"| {label} | {ret.mean():.1f} | [{lo:.1f}, {hi:.1f}] | {falls:.0%} |")
    lines += [
        "",
        "| comparator | K | mean return | falls | vs best single [95% CI], p | verdict | vs K = 1 [95% CI], p "
        "| base actions / budget | share of steps per candidate |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    table = []
    for (comparator, k), r in runs.items():
        vs_best, call = _paired(r["returns"], singles[best]["returns"])
        vs_one = _paired(r["returns"], runs[(comparator, 1)]["returns"])[0] if k > 1 else None
        mean = float(torch.tensor(r["returns"], dtype=torch.float64).mean())
        shares = " / ".join(f"{s:.1%}" for s in r["choice_share"])
        lines.append(
            f"| {comparator} | {k} | {mean:.1f} | {sum(r['falls']) / len(r['falls']):.0%} | {_interval(vs_best)} | "
            f"{call} | {'-' if vs_one is None else _interval(vs_one)} | "
            f"{sum(r['base_count']) / len(r['base_count']):.1f} / {budget:.0f} | {shares} |"
        )
        table.append({"comparator": comparator, "K": k, "mean": mean, "vs_best": vs_best, "vs_k1": vs_one, **r})
    lines += ["", "Share of steps: candidates 0..K-1, then the alternative (alive steps of the first episode)."]
    return "\n".join(lines) + "\n", best, table


def goal_rates_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    """Goal-reaching rates with 95% Clopper-Pearson intervals, one row per policy (``goal_summary``'s rows).

    Examples:
        >>> print(goal_rates_markdown([{"policy": "alt", "reached_G": 9, "episodes": 10, "rate": 0.9}]), end="")
        | policy | reached G | rate | 95% Clopper-Pearson | base actions mean / max | budget |
        |---|---|---|---|---|---|
        | alt | 9/10 | 0.900 | [0.555, 0.997] | - | - |
    """
    lines = [
        "| policy | reached G | rate | 95% Clopper-Pearson | base actions mean / max | budget |",
        "|---|---|---|---|---|---|",
    ]
    for r in rows:
        lo, hi = clopper_pearson(r["reached_G"], r["episodes"], level=0.95)
        counts = f"{r['base_count_mean']:.1f} / {r['base_count_max']}" if "base_count_mean" in r else "-"
        budget = f"{r['relax_total']:.0f}" if "relax_total" in r else "-"
        lines.append(
            f"| {r['policy']} | {r['reached_G']}/{r['episodes']} | {r['rate']:.3f} | [{lo:.3f}, {hi:.3f}] "
            f"| {counts} | {budget} |"
        )
    return "\n".join(lines) + "\n"
