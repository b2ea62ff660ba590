"""The files of an evaluation (``scripts/evaluate.py``): the paper's Table 1 with the paired comparisons, and figures.

:func:`write_tables` writes ``results.md`` (:func:`results_markdown`), ``results.csv`` and ``results.json``;
:func:`write_figures` writes ``returns.png``, ``base_fraction.png``, ``policy_states.png`` and ``base_count.png``;
:func:`rewrite_tables` writes the tables again from a saved ``results.json`` (``scripts/evaluate.py --render-only``).
The rows and comparisons are :mod:`~torchrl_multicalf.evaluation.paired_comparison`'s.
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.evaluation.pair_map import MEANINGFUL_FRACTION
from torchrl_multicalf.evaluation.paired_comparison import paired_comparison, recommendation
from torchrl_multicalf.evaluation.stats import format_p
from torchrl_multicalf.schedules import RelaxSchedule

__all__ = ["results_markdown", "rewrite_tables", "start_line", "write_figures", "write_tables"]


def start_line(
    components: Sequence[tuple[str, str, str | None]],
    *,
    episodes: int,
    max_episode_steps: int,
    env: str,
    seed: int,
    out: str | os.PathLike,
) -> str:
    """What an evaluation will do, said before it starts: the policies, the episodes and where the results go.

    Args:
        components (sequence of tuple): ``(name, role, file)`` of each component evaluated alone: its name in the
            tables, its role (``"base"`` or ``"alternative"``, shown when the name is not the role) and its
            checkpoint (``None`` for none). Multi-CALF comes last.

    Keyword Args:
        episodes (int): episodes per policy.
        max_episode_steps (int): the rollout's length.
        env (str): the env id.
        seed (int): the env seed.
        out (path-like): the run folder.

    Examples:
        >>> components = [("TD3", "base", "checkpoints/hopper-v5/td3.pt"), ("alternative", "alternative", None)]
        >>> print(start_line(components, episodes=30, max_episode_steps=1000, env="Hopper-v5", seed=0, out="run"))
        evaluating TD3 (base, checkpoints/hopper-v5/td3.pt), alternative, Multi-CALF on 30 episodes each of at most \
1000 steps (Hopper-v5, env.seed=0; fewer with env.num_envs=N); results go to run
    """
    policies = []
    for name, role, file in components:
        about = [role] if name != role else []
        about += [file] if file is not None else []
        policies.append(f"{name} ({', '.join(about)})" if about else name)
    policies.append("Multi-CALF")
    return (
        f"evaluating {', '.join(policies)} on {episodes} episodes each of at most {max_episode_steps} "
        f"steps ({env}, env.seed={seed}; fewer with env.num_envs=N); results go to {out}"
    )


def results_markdown(
    rows: Sequence[Mapping[str, Any]], comparisons: Sequence[Mapping[str, Any]], extra: Mapping[str, Any]
) -> str:
    """``results.md``: one line per policy, the unfinished episodes, each paired comparison, the base actions
    against the budget and the :func:`~torchrl_multicalf.evaluation.paired_comparison.recommendation`.

    Args:
        rows (sequence of dict): one per policy
            (:func:`~torchrl_multicalf.evaluation.paired_comparison.summarize_policy`), Multi-CALF last.
        comparisons (sequence of dict): Multi-CALF against each component
            (:func:`~torchrl_multicalf.evaluation.paired_comparison.paired_comparison`), the better one first.
        extra (dict): ``level``, ``max_episode_steps``, ``base_count_mean``, ``base_count_max`` and
            ``relax_total``.

    Examples:
        >>> row = {"policy": "base", "mean_return": 2.0, "std_return": 1.0, "ci_low": 1.0, "ci_high": 3.0,
        ...        "mean_length": 4.0, "fall_rate": 0.5, "episodes": 3, "unfinished": 1}
        >>> extra = {"level": 0.95, "max_episode_steps": 5, "base_count_mean": 1.5, "base_count_max": 3,
        ...          "relax_total": 4.0}
        >>> print(results_markdown([row], [], extra))
        | policy | mean return | std | 95% bootstrap CI | mean episode length | falls | episodes |
        |---|---|---|---|---|---|---|
        | base | 2.0 | 1.0 | [1.0, 3.0] | 4.0 | 50% | 3 |
        <BLANKLINE>
        Unfinished episodes (not ended within the rollout of 5 steps; left out of the means above and of the paired \
comparisons below): base 1.
        <BLANKLINE>
        <BLANKLINE>
        Multi-CALF base actions per episode: mean 1.50, max 3, bound relax.total() = 4.00.
        <BLANKLINE>
    """
    level = round(100 * extra["level"])
    goal = all("goal_rate" in r for r in rows) and bool(rows)
    lines = [
        f"| policy | mean return | std | {level}% bootstrap CI | mean episode length | falls | "
        + ("goal reached | " if goal else "")
        + "episodes |",
        "|---|---|---|---|---|---|" + ("---|" if goal else "") + "---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['policy']} | {r['mean_return']:.1f} | {r['std_return']:.1f} | "
            f"[{r['ci_low']:.1f}, {r['ci_high']:.1f}] | {r['mean_length']:.1f} | {r['fall_rate']:.0%} | "
            + (f"{r['goal_rate']:.0%} | " if goal else "")
            + f"{r['episodes']} |"
        )
    unfinished = [f"{r['policy']} {r['unfinished']}" for r in rows if r.get("unfinished")]
    if unfinished:
        lines += [
            "",
            f"Unfinished episodes (not ended within the rollout of {extra['max_episode_steps']} steps; left out of the "
            f"means above and of the paired comparisons below): {', '.join(unfinished)}.",
        ]
    lines.append("")
    for c in comparisons:
        lines.append(
            f"Paired comparison (same initial states): Multi-CALF - {c['against']} = {c['mean_difference']:.1f} "
            f"per episode, {level}% bootstrap CI [{c['ci_low']:.1f}, {c['ci_high']:.1f}] "
            f"(half-width {(c['ci_high'] - c['ci_low']) / 2:.1f}), sign-flip permutation p = {format_p(c['p_value'])} "
            f"({c['pairs']} pairs)."
        )
    lines += [
        "",
        f"Multi-CALF base actions per episode: mean {extra['base_count_mean']:.2f}, max {extra['base_count_max']}, "
        f"bound relax.total() = {extra['relax_total']:.2f}"
        + (f"; the alternative acted at {extra['alt_share']:.1%} of the steps." if "alt_share" in extra else "."),
    ]
    if comparisons:
        lines += ["", recommendation(comparisons[0], extra)]
    return "\n".join(lines) + "\n"


def write_tables(
    out: str | os.PathLike,
    rows: Sequence[Mapping[str, Any]],
    comparisons: Sequence[Mapping[str, Any]],
    extra: Mapping[str, Any],
) -> str:
    """Writes ``results.md`` (:func:`results_markdown`), ``results.csv`` (the rows without their returns) and
    ``results.json`` (rows, comparisons, and ``extra``); returns the markdown.

    ``results.json``'s ``comparison`` is the first comparison (against the better component), ``None`` without any.

    Args:
        out (path-like): the run folder.
        rows (sequence of dict): as for :func:`results_markdown`, each with its ``returns``.
        comparisons (sequence of dict): as for :func:`results_markdown`.
        extra (dict): as for :func:`results_markdown`, and anything else ``results.json`` keeps.

    Examples:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp())
        >>> row = {"policy": "base", "mean_return": 2.0, "std_return": 1.0, "ci_low": 1.0, "ci_high": 3.0,
        ...        "mean_length": 4.0, "fall_rate": 0.5, "episodes": 3, "returns": [1.0, 2.0, 3.0]}
        >>> extra = {"level": 0.95, "max_episode_steps": 5, "base_count_mean": 1.5, "base_count_max": 3,
        ...          "relax_total": 4.0}
        >>> _ = write_tables(out, [row], [], extra)
        >>> print((out / "results.csv").read_text())
        policy,mean_return,std_return,ci_low,ci_high,mean_length,fall_rate,episodes
        base,2.0,1.0,1.0,3.0,4.0,0.5,3
        <BLANKLINE>
        >>> sorted(json.loads((out / "results.json").read_text()))
        ['base_count_max', 'base_count_mean', 'comparison', 'comparisons', 'level', 'max_episode_steps', \
'relax_total', 'rows']
    """
    out = Path(out)
    md = results_markdown(rows, comparisons, extra)
    atomic_write((out / "results.md"), md)
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[k for k in rows[0] if k != "returns"])
        writer.writeheader()
        for r in rows:
            writer.writerow({k: v for k, v in r.items() if k != "returns"})
    comparison = comparisons[0] if comparisons else None
    payload = {"rows": rows, "comparison": comparison, "comparisons": comparisons, **extra}
    atomic_write((out / "results.json"), json.dumps(payload, indent=2))
    return md


def rewrite_tables(
    out: str | os.PathLike,
    *,
    resamples: int = 10_000,
    seed: int = 0,
    meaningful: float = MEANINGFUL_FRACTION,
) -> tuple[str, list[tuple[str, str | None, str]]]:
    """Writes ``results.md``, ``.csv`` and ``.json`` again from a saved ``results.json``, no rollout: the paired
    comparisons computed again from the rows' per-episode ``returns`` (episode ``i`` of every policy from the same
    initial state), so their verdicts follow the current rule
    (:func:`~torchrl_multicalf.evaluation.pair_map.verdict`, minimum meaningful difference ``meaningful``).

    Only the verdicts may change: the recomputed mean difference, CI and p-value must equal the saved ones (the run's
    bootstrap ``resamples`` and ``seed``, ``results.json``'s ``level``), else ``ValueError``; so must the pairs,
    which needs every episode finished (no ``unfinished`` count: which episodes ended is not saved).

    Args:
        out (path-like): the run folder.

    Keyword Args:
        resamples (int): the run's bootstrap resamples (``stats.bootstrap_resamples``). Defaults to ``10_000``.
        seed (int): the run's bootstrap seed (``stats.seed``). Defaults to ``0``.
        meaningful (float): the minimum meaningful difference as a fraction of the component's per-episode
            standard deviation. Defaults to ``0.1``.

    Returns:
        The markdown, and ``(against, old verdict, new verdict)`` for each comparison.

    Examples:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp())
        >>> returns = {"base": [-330.0 + (i % 7) * 10 for i in range(30)]}
        >>> returns["Multi-CALF"] = [r + 0.08 + (i % 2) * 0.01 for i, r in enumerate(returns["base"])]
        >>> rows = [{"policy": k, "mean_return": sum(v) / 30, "std_return": 20.0, "ci_low": 0.0, "ci_high": 0.0,
        ...          "mean_length": 5.0, "fall_rate": 0.0, "episodes": 30, "returns": v} for k, v in returns.items()]
        >>> extra = {"level": 0.95, "max_episode_steps": 5, "base_count_mean": 1.5, "base_count_max": 3,
        ...          "relax_total": 4.0}
        >>> _ = write_tables(out, rows, [], extra)
        >>> md, changed = rewrite_tables(out, resamples=200)   # a first pass: no saved comparison to check
        >>> changed, "**no meaningful difference**" in md.splitlines()[-1]   # +0.085 on returns of about -300
        ([('base', None, 'no meaningful difference')], True)
    """
    out = Path(out)
    saved = json.loads((out / "results.json").read_text())
    rows = saved["rows"]
    extra = {k: v for k, v in saved.items() if k not in ("rows", "comparison", "comparisons")}
    level = saved["level"]
    n = {len(r["returns"]) for r in rows}
    if len(n) != 1 or any(r.get("unfinished") for r in rows):
        raise ValueError(
            f"{out / 'results.json'}: the policies' returns are not one episode each per initial state "
            f"(lengths {sorted(n)}, unfinished {[r.get('unfinished', 0) for r in rows]}): they cannot be paired again."
        )
    episodes = {r["policy"]: {"returns": r["returns"], "finished": [True] * len(r["returns"])} for r in rows}
    mc = episodes["Multi-CALF"]
    singles = sorted((r for r in rows if r["policy"] != "Multi-CALF"), key=lambda r: -r["mean_return"])
    stats = {"level": level, "resamples": resamples, "seed": seed, "meaningful": meaningful}
    comparisons = [paired_comparison(mc, episodes[r["policy"]], r["policy"], **stats) for r in singles]
    old = {
        c["against"]: c for c in saved.get("comparisons") or ([saved["comparison"]] if saved.get("comparison") else [])
    }
    for c in comparisons:
        before = old.get(c["against"])
        if before is None:
            continue
        for key in ("pairs", "mean_difference", "ci_low", "ci_high", "p_value"):
            if key in before and not math.isclose(before[key], c[key], rel_tol=1e-9, abs_tol=1e-12):
                raise ValueError(
                    f"{out / 'results.json'}: Multi-CALF - {c['against']}: {key} {c[key]!r} recomputed, "
                    f"{before[key]!r} saved: the run used other statistics settings."
                )
    md = write_tables(out, rows, comparisons, extra)
    return md, [(c["against"], old.get(c["against"], {}).get("verdict"), c["verdict"]) for c in comparisons]


def write_figures(
    out: str | os.PathLike,
    rows: Sequence[Mapping[str, Any]],
    use_base: torch.Tensor,
    alive: torch.Tensor,
    relax: RelaxSchedule,
    observations: torch.Tensor,
) -> list[Path]:
    """Writes ``returns.png`` (each policy's returns with the mean and CI), ``base_fraction.png`` (the fraction of
    base actions against the step index, beside ``rho_t``), ``policy_states.png`` (which policy acted in which
    states) and ``base_count.png`` (base actions per episode against ``relax.total()``).

    Args:
        out (path-like): the run folder.
        rows (sequence of dict): one per policy, with ``policy``, ``returns``, ``mean_return``, ``ci_low`` and
            ``ci_high``.
        use_base (torch.Tensor): Multi-CALF took the base's action, ``[N, T]`` bool.
        alive (torch.Tensor): the step belongs to the env's first episode, ``[N, T]`` bool.
        relax (RelaxSchedule): Multi-CALF's acceptance schedule.
        observations (torch.Tensor): Multi-CALF's observations, ``[N, T, obs_dim]`` (the first two are plotted).

    Returns:
        the files written.

    Examples:
        >>> import tempfile
        >>> from torchrl_multicalf import GeometricRelax
        >>> row = {"policy": "base", "returns": [1.0, 2.0, 3.0], "mean_return": 2.0, "ci_low": 1.0, "ci_high": 3.0}
        >>> use = torch.tensor([[True, False, True], [False, False, False]])
        >>> paths = write_figures(tempfile.mkdtemp(), [row], use, torch.ones(2, 3, dtype=torch.bool),
        ...                       GeometricRelax(0.8, 0.9), torch.zeros(2, 3, 2))
        >>> [p.name for p in paths]
        ['returns.png', 'base_fraction.png', 'policy_states.png', 'base_count.png']
    """
    from matplotlib.figure import Figure  # the object API: no backend is chosen for the caller

    out = Path(out)
    written = [out / f"{name}.png" for name in ("returns", "base_fraction", "policy_states", "base_count")]
    counts = (use_base & alive).sum(-1)

    fig = Figure(figsize=(5, 3.5))
    ax = fig.subplots()
    for i, r in enumerate(rows):
        ys = r["returns"]
        ax.scatter([i + 0.08 * (j % 5 - 2) for j in range(len(ys))], ys, s=12, alpha=0.7)
        ax.errorbar(
            i + 0.3,
            r["mean_return"],
            yerr=[[r["mean_return"] - r["ci_low"]], [r["ci_high"] - r["mean_return"]]],
            fmt="ks",
            capsize=3,
        )
    ax.set_xticks(range(len(rows)), [r["policy"] for r in rows])
    ax.set_ylabel("episode return")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(written[0], dpi=120)

    alive_n = alive.sum(0).clamp_min(1)
    frac = (use_base & alive).sum(0) / alive_n
    steps = torch.arange(frac.numel())
    fig = Figure(figsize=(6, 3.5))
    ax = fig.subplots()
    ax.plot(steps, frac, lw=1, label="fraction of base actions (episodes alive at t)")
    ax.plot(steps, relax(steps).flatten(), "--", label=r"$\rho_t$")
    ax.set_xlabel("step t")
    ax.set_ylabel("probability")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(written[1], dpi=120)

    obs = observations.reshape(-1, observations.shape[-1])
    mask = alive.reshape(-1)
    used = use_base.reshape(-1)
    fig = Figure(figsize=(5, 4))
    ax = fig.subplots()
    for sel, label, size, alpha in ((mask & ~used, "alternative acted", 2, 0.2), (mask & used, "base acted", 8, 0.9)):
        ax.scatter(obs[sel, 0], obs[sel, 1], label=label, s=size, alpha=alpha)
    ax.set_xlabel("observation[0]")
    ax.set_ylabel("observation[1]")
    ax.set_title("Multi-CALF: which policy acted where")
    ax.legend()
    fig.tight_layout()
    fig.savefig(written[2], dpi=120)

    fig = Figure(figsize=(5, 3.5))
    ax = fig.subplots()
    ax.hist(counts.tolist(), bins=max(5, int(counts.max()) + 1), alpha=0.8)
    ax.axvline(relax.total(), color="r", ls="--", label=f"relax.total() = {relax.total():.1f}")
    ax.axvline(float(counts.float().mean()), color="k", ls=":", label=f"mean = {float(counts.float().mean()):.1f}")
    ax.set_xlabel("base actions per episode")
    ax.set_ylabel("episodes")
    ax.legend()
    fig.tight_layout()
    fig.savefig(written[3], dpi=120)
    return written
