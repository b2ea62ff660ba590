"""The map over pairs: where does Multi-CALF beat the better of its two policies, and where does it cost?

One *cell* is one job of a sweep over pairs (``scripts/evaluate.py -m +sweep=pairs``): a base file, an
alternative file and a role assignment (``agents.swap``), with Multi-CALF's paired difference against the better
component (``gain`` and its CI), the components' mean returns and how often each falls. ``scripts/aggregate.py``
collects the cells and calls :func:`write_pair_map`; ``scripts/aggregate.py --render-only`` writes the map again from
a saved ``jobs.csv`` (:func:`read_pair_jobs`), each cell judged again by the current :func:`verdict` (:func:`rejudge`).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.evaluation.stats import format_p, min_pairs

__all__ = [
    "MEANINGFUL_FRACTION",
    "PAIR_KEYS",
    "VERDICTS",
    "cell_label",
    "manifest_margin",
    "meaningful_margin",
    "pair_table",
    "read_pair_jobs",
    "rejudge",
    "verdict",
    "verdict_counts",
    "write_pair_map",
]

#: The swept keys that make a sweep a sweep over pairs (the third is optional).
PAIR_KEYS = ("agents.base", "agents.alt", "agents.swap")
#: The columns of ``pairs.csv``, in order.
COLUMNS = (
    "agents.base",
    "agents.alt",
    "agents.swap",
    "base_policy",
    "alt_policy",
    "base_mean_return",
    "alt_mean_return",
    "gap",
    "mean_return",
    "better",
    "gain",
    "gain_ci_low",
    "gain_ci_high",
    "gain_p",
    "gain_margin",
    "verdict",
    "base_fall_rate",
    "alt_fall_rate",
    "base_count_mean",
    "relax_total",
)


#: The outcomes of a paired comparison against the better component.
VERDICTS = ("pays", "costs", "no meaningful difference", "inconclusive", "too few episodes")
#: The default minimum meaningful difference: this fraction of the compared component's per-episode standard
#: deviation (a gain of +0.08 on returns of about -330 that spread by about 50 is no gain a user would act on).
MEANINGFUL_FRACTION = 0.1


def meaningful_margin(component_returns, fraction: float = MEANINGFUL_FRACTION) -> float:
    """The minimum meaningful difference against a component: ``fraction`` times its returns' population standard
    deviation (0 for ``fraction = 0``: every significant difference counts).

    Examples:
        >>> round(meaningful_margin([-300.0, -360.0, -330.0, -330.0]), 6)   # 0.1 of a spread of 21.2
        2.12132
        >>> meaningful_margin([1.0, 3.0], fraction=0.0)
        0.0
    """
    import numpy as np

    if not (isinstance(fraction, (int, float)) and fraction >= 0):
        raise ValueError(f"the meaningful fraction must be a number >= 0; got {fraction!r}.")
    return float(fraction * np.asarray(component_returns, dtype=np.float64).std())


def verdict(
    ci_low: float, ci_high: float, p_value: float, pairs: int, *, alpha: float = 0.05, margin: float = 0.0
) -> str:
    """The outcome of Multi-CALF minus the better component: the bootstrap CI and the sign-flip test must agree.

    ``"too few episodes"`` below :func:`~torchrl_multicalf.evaluation.stats.min_pairs` pairs (no sample that
    small can reach ``p < alpha``, while a percentile bootstrap on 3 or 4 pairs can exclude 0); ``"no meaningful
    difference"`` when the whole CI lies inside ``(-margin, margin)`` (the minimum meaningful difference,
    :func:`meaningful_margin`; a significant +0.08 per episode on returns of -330 is not a gain to act on);
    ``"pays"`` when the CI lies above 0 *and* the test gives ``p < alpha``, ``"costs"`` when it lies below 0 and
    ``p < alpha``; else ``"inconclusive"``.

    Args:
        ci_low (float): lower end of the CI of the paired difference.
        ci_high (float): its upper end.
        p_value (float): the two-sided sign-flip p-value of the same pairs.
        pairs (int): how many pairs.

    Keyword Args:
        alpha (float): significance level (``1 -`` the CI's level). Defaults to ``0.05``.
        margin (float): the minimum meaningful difference (>= 0). Defaults to ``0.0`` (none).

    Examples:
        >>> verdict(0.5, 3.0, 0.01, 30), verdict(-3.0, -0.5, 0.01, 30), verdict(-1.0, 1.0, 0.5, 30)
        ('pays', 'costs', 'inconclusive')
        >>> verdict(-3.0, -0.5, 0.125, 4)  # tutorial 03's case: a CI below 0 on 4 pairs, p = 2 / 2**4
        'too few episodes'
        >>> verdict(0.5, 3.0, 0.07, 30)  # the CI and the test disagree
        'inconclusive'
        >>> verdict(0.02, 0.15, 0.001, 30, margin=5.0)   # significant, but inside the minimum meaningful difference
        'no meaningful difference'
    """
    if pairs < min_pairs(alpha):
        return "too few episodes"
    if margin > 0 and -margin < ci_low and ci_high < margin:
        return "no meaningful difference"
    if p_value < alpha and ci_low > 0:
        return "pays"
    if p_value < alpha and ci_high < 0:
        return "costs"
    return "inconclusive"


def verdict_counts(rows: Sequence[dict[str, Any]]) -> dict[str, int]:
    """How many rows have each verdict.

    Examples:
        >>> verdict_counts([{"verdict": "pays"}, {"verdict": "costs"}, {"verdict": "pays"}])
        {'pays': 2, 'costs': 1, 'no meaningful difference': 0, 'inconclusive': 0, 'too few episodes': 0}
    """
    return {v: sum(r["verdict"] == v for r in rows) for v in VERDICTS}


def rejudge(job: dict[str, Any], margin: float, *, margin_error: float = 0.0, alpha: float = 0.05) -> dict[str, Any]:
    """A saved cell judged again by the current :func:`verdict`, from its ``gain_ci_low``/``high``, ``gain_p`` and
    ``episodes`` (the pairs), with the minimum meaningful difference ``margin``: a copy with ``gain_margin`` and
    ``verdict`` replaced (the old verdict as ``old_verdict``).

    ``margin_error`` bounds how far the margin may be off (e.g. computed from a rounded standard deviation): the
    verdict must be the same at both ends of ``margin +- margin_error`` (it is monotone in the margin), else
    ``ValueError``.

    Examples:
        >>> cell = {"gain_ci_low": -60.0, "gain_ci_high": -5.0, "gain_p": 0.053, "episodes": 30, "verdict": "costs"}
        >>> new = rejudge(cell, 10.0)
        >>> new["verdict"], new["old_verdict"], new["gain_margin"]   # the CI alone made it "costs" before
        ('inconclusive', 'costs', 10.0)
        >>> rejudge({**cell, "gain_ci_low": -0.2, "gain_ci_high": 0.1}, 0.5)["verdict"]
        'no meaningful difference'
        >>> rejudge({**cell, "gain_ci_low": -0.2, "gain_ci_high": 0.5}, 0.5, margin_error=0.01)
        Traceback (most recent call last):
        ...
        ValueError: the verdict of cell ? depends on the margin within 0.5 +- 0.01: no meaningful difference \
at 0.51, inconclusive at 0.49.
    """
    lo, hi, p, pairs = (
        float(job["gain_ci_low"]),
        float(job["gain_ci_high"]),
        float(job["gain_p"]),
        int(job["episodes"]),
    )
    ends = [
        verdict(lo, hi, p, pairs, alpha=alpha, margin=max(m, 0.0))
        for m in (margin + margin_error, margin - margin_error)
    ]
    if ends[0] != ends[1]:
        raise ValueError(
            f"the verdict of cell {job.get('job', '?')} depends on the margin within {margin:g} +- {margin_error:g}: "
            f"{ends[0]} at {margin + margin_error:g}, {ends[1]} at {margin - margin_error:g}."
        )
    return {**job, "gain_margin": margin, "verdict": ends[0], "old_verdict": job.get("verdict")}


def manifest_margin(
    job: dict[str, Any], manifest: Sequence[dict[str, Any]], fraction: float = MEANINGFUL_FRACTION
) -> tuple[float, float]:
    """The minimum meaningful difference of a cell whose episodes were not kept, from the better component's row of
    a checkpoint manifest evaluated on the same episodes (``file``, ``eval_return_mean``, ``eval_return_std`` with
    ``ddof = 1`` as ``torch.std`` gives it, ``eval_episodes``; the ladder's ``manifest.csv``), and how far off it may
    be from the std's rounding to 2 decimals: ``(margin, margin_error)``.

    The better component is the role with the higher mean (``base_mean_return`` / ``alt_mean_return``, the roles
    the cell ran with); its manifest mean must equal the cell's to the rounding (0.005), else ``ValueError``: the
    manifest did not see the cell's episodes.

    Examples:
        >>> manifest = [{"file": "td3_a.pt", "eval_return_mean": "950.00", "eval_return_std": "10.00",
        ...              "eval_episodes": "30"}]
        >>> cell = {"agents.base": "ladder/td3_a.pt", "agents.alt": "ladder/ppo_b.pt", "agents.swap": False,
        ...         "base_mean_return": 950.001, "alt_mean_return": 900.0}
        >>> m, err = manifest_margin(cell, manifest)
        >>> round(m, 4), round(err, 6)   # 0.1 * 10.00 * sqrt(29 / 30), the std's rounding times 0.1 * sqrt(29 / 30)
        (0.9832, 0.000492)
    """
    swap = job.get("agents.swap") in (True, "True", "true")
    acting = {"base": job["agents.alt" if swap else "agents.base"], "alt": job["agents.base" if swap else "agents.alt"]}
    role = "base" if float(job["base_mean_return"]) >= float(job["alt_mean_return"]) else "alt"
    name = Path(str(acting[role])).name
    row = next((r for r in manifest if r["file"] == name), None)
    if row is None:
        raise ValueError(f"{name} is not in the manifest.")
    if abs(float(row["eval_return_mean"]) - float(job[f"{role}_mean_return"])) > 0.005 + 1e-9:
        raise ValueError(
            f"{name}: the manifest's mean {row['eval_return_mean']} is not the cell's {job[f'{role}_mean_return']}: "
            "not the same episodes."
        )
    n = int(row["eval_episodes"])
    to_population = math.sqrt((n - 1) / n)  # meaningful_margin takes the population std (ddof = 0)
    return fraction * float(row["eval_return_std"]) * to_population, fraction * 0.005 * to_population


def read_pair_jobs(path: str | Path) -> list[dict[str, Any]]:
    """The finished cells of a saved ``jobs.csv`` (``scripts/aggregate.py``'s), as :func:`write_pair_map` takes
    them: numbers as floats, ``agents.swap`` as a bool, empty fields as ``None``.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "jobs.csv"
        >>> _ = path.write_text("job,status,agents.swap,gain,verdict,better\\n0,ok,True,-2.5,costs,TD3\\n"
        ...                     "1,failed,,,,\\n")
        >>> read_pair_jobs(path)
        [{'job': '0', 'status': 'ok', 'agents.swap': True, 'gain': -2.5, 'verdict': 'costs', 'better': 'TD3'}]
    """
    text = {"job", "status", "verdict", "better", "agents.base", "agents.alt", "overrides", "error", "sweep"}

    def value(key: str, raw: str) -> Any:
        if raw == "":
            return None
        if key == "agents.swap":
            return raw == "True"
        if key in text:
            return raw
        try:
            return float(raw)
        except ValueError:
            return raw

    with open(path, newline="") as f:
        rows = [{k: value(k, v) for k, v in r.items()} for r in csv.DictReader(f)]
    return [r for r in rows if r.get("status") == "ok"]


def cell_label(path: Any) -> str:
    """A short label for a checkpoint path: its file name without folder and suffix.

    Examples:
        >>> cell_label("checkpoints/hopper-v5/ladder/td3_s1_00300000.pt")
        'td3_s1_00300000'
    """
    return Path(str(path)).stem


def pair_table(jobs: Sequence[dict[str, Any]]) -> list[dict[str, Any]]:
    """One row per finished cell, in the job order: the columns of :data:`COLUMNS`.

    ``gap`` is the base's mean return minus the alternative's (the roles the cell ran with), ``swap`` a bool.

    Examples:
        >>> job = {"agents.base": "a.pt", "agents.alt": "b.pt", "agents.swap": True, "base_mean_return": 10.0,
        ...        "alt_mean_return": 30.0, "gain": 2.0, "better": "B"}
        >>> row = pair_table([job])[0]
        >>> row["gap"], row["agents.swap"], row["base_policy"], row["verdict"]
        (-20.0, True, 'b', None)
    """
    rows = []
    for job in jobs:
        row = {k: job.get(k) for k in COLUMNS}
        row["agents.swap"] = bool(job.get("agents.swap") or False)
        base, alt = (
            (job.get("agents.alt"), job.get("agents.base"))
            if row["agents.swap"]
            else (
                job.get("agents.base"),
                job.get("agents.alt"),
            )
        )
        row["base_policy"], row["alt_policy"] = cell_label(base), cell_label(alt)
        b, a = row["base_mean_return"], row["alt_mean_return"]
        row["gap"] = b - a if b is not None and a is not None else None
        rows.append(row)
    return rows


def _fmt(value: Any, spec: str = ".1f") -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return ""
    return format(value, spec)


def write_pair_map(jobs: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    """Writes ``pairs.md``, ``pairs.csv``, ``pairs_heatmap_*.png`` (one per role assignment) and ``pairs_scatter.png``.

    Args:
        jobs (sequence of dict): finished jobs as ``scripts/aggregate.py`` reads them (the swept keys resolved,
            plus ``gain``, ``gain_ci_low``/``high``, ``verdict``, ``better``, ``base_``/``alt_mean_return`` and
            ``base_``/``alt_fall_rate``).
        out (Path): the output folder.

    Returns:
        the files written.
    """
    import numpy as np
    from matplotlib.figure import Figure  # the object API: no backend is chosen for the caller

    rows = pair_table(jobs)
    written = [out / "pairs.csv", out / "pairs.md"]
    with open(written[0], "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(COLUMNS))
        writer.writeheader()
        writer.writerows(rows)

    verdicts = verdict_counts(rows)
    lines = [
        f"{len(rows)} cells: Multi-CALF **pays** against the better component in {verdicts['pays']}, "
        f"**costs** in {verdicts['costs']}, inconclusive in {verdicts['inconclusive']}"
        + (
            f", no meaningful difference in {verdicts['no meaningful difference']}"
            if verdicts["no meaningful difference"]
            else ""
        )
        + (
            f", too few episodes for a verdict in {verdicts['too few episodes']}"
            if verdicts["too few episodes"]
            else ""
        )
        + " (95% paired bootstrap CI and sign-flip test, both).",
        "",
        "| base | alternative | base mean | alt mean | gap | Multi-CALF | better | gain | 95% CI | p | verdict "
        "| base falls | alt falls | base actions |",
        "|" + "---|" * 14,
    ]
    for r in rows:
        p = "" if r["gain_p"] is None else format_p(r["gain_p"])
        lines.append(
            f"| {r['base_policy']} | {r['alt_policy']} | {_fmt(r['base_mean_return'])} | {_fmt(r['alt_mean_return'])} "
            f"| {_fmt(r['gap'])} | {_fmt(r['mean_return'])} | {r['better'] or ''} | {_fmt(r['gain'], '+.1f')} "
            f"| [{_fmt(r['gain_ci_low'], '+.1f')}, {_fmt(r['gain_ci_high'], '+.1f')}] | {p} "
            f"| {r['verdict'] or ''} | {_fmt(r['base_fall_rate'], '.0%')} | {_fmt(r['alt_fall_rate'], '.0%')} "
            f"| {_fmt(r['base_count_mean'], '.1f')} |"
        )
    atomic_write(written[1], "\n".join(lines) + "\n")

    gains = [r["gain"] for r in rows if r["gain"] is not None]
    scale = max((abs(g) for g in gains), default=1.0) or 1.0
    for swap in sorted({r["agents.swap"] for r in rows}):
        sub = [r for r in rows if r["agents.swap"] == swap]
        ys = sorted({cell_label(r["agents.base"]) for r in sub})
        xs = sorted({cell_label(r["agents.alt"]) for r in sub})
        grid = np.full((len(ys), len(xs)), np.nan)
        text = [["" for _ in xs] for _ in ys]
        for r in sub:
            i, j = ys.index(cell_label(r["agents.base"])), xs.index(cell_label(r["agents.alt"]))
            if r["gain"] is not None:
                grid[i, j] = r["gain"]
                mark = {"pays": "+", "costs": "-"}.get(r["verdict"] or "", "")
                text[i][j] = f"{r['gain']:+.0f}{mark}"
        fig = Figure(figsize=(1.3 * len(xs) + 3, 0.6 * len(ys) + 2))
        ax = fig.subplots()
        im = ax.imshow(grid, cmap="RdBu", vmin=-scale, vmax=scale, aspect="auto")
        for i in range(len(ys)):
            for j in range(len(xs)):
                ax.text(j, i, text[i][j], ha="center", va="center", fontsize=8)
        ax.set_xticks(range(len(xs)), xs, rotation=30, ha="right")
        ax.set_yticks(range(len(ys)), ys)
        role = "agents.alt acts as the base" if swap else "agents.base acts as the base"
        title = f"Multi-CALF minus the better component ({role})\n+ / -: pays / costs (95% CI and sign-flip test)"
        ax.set_title(title, fontsize=9)
        fig.colorbar(im, ax=ax, label="return difference per episode")
        fig.tight_layout()
        path = out / f"pairs_heatmap_swap={swap}.png"
        fig.savefig(path, dpi=120)
        written.append(path)

    fig = Figure(figsize=(13, 4))
    axes = fig.subplots(1, 3, sharey=True)
    for ax, key, label in (
        (axes[0], "gap", "base mean return minus alternative's"),
        (axes[1], "base_fall_rate", "base's fall rate"),
        (axes[2], "alt_fall_rate", "alternative's fall rate"),
    ):
        for swap, marker in ((False, "o"), (True, "s")):
            sub = [r for r in rows if r["agents.swap"] == swap and r["gain"] is not None and r[key] is not None]
            if not sub:
                continue
            x = np.array([r[key] for r in sub], dtype=float)
            y = np.array([r["gain"] for r in sub], dtype=float)
            err = np.array([[r["gain"] - r["gain_ci_low"], r["gain_ci_high"] - r["gain"]] for r in sub]).T
            ax.errorbar(x, y, yerr=err, fmt=marker, ms=4, alpha=0.7, capsize=2, label=f"swap={swap}")
        ax.axhline(0, color="k", lw=0.8)
        ax.set_xlabel(label)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("Multi-CALF minus better component")
    axes[0].legend(fontsize=8)
    fig.tight_layout()
    path = out / "pairs_scatter.png"
    fig.savefig(path, dpi=120)
    written.append(path)
    return written
