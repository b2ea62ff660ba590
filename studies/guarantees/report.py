"""The guarantee checks run and reported: ``report.md``, ``report.json`` and figures (``studies/guarantees/verify.py``).

:func:`verify_linear` checks Theorems 1-2 and Corollary 1 on the linear system, where the bounds are in closed
form; :func:`verify_pendulum` gives the goal-reaching rates, base-action counts, reaching times and 200-step
returns on ``Pendulum-v1``. The policies, envs and per-run summaries are
:mod:`~studies.guarantees.checks`'.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig

from studies.guarantees.checks import (
    d_max_guarded,
    goal_summary,
    guarded_multicalf,
    linear_components,
    linear_rollout,
    pendulum_bases,
    pendulum_rollout,
    scalar_summaries,
)
from torchrl_multicalf import GeometricRelax
from torchrl_multicalf.agents.components import resolve
from torchrl_multicalf.agents.loaders import load_value
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs.goal_distance import BoxGoalDistance
from torchrl_multicalf.schedules import RelaxSchedule

__all__ = ["plot_base_count", "plot_goal_distance", "verify_linear", "verify_pendulum"]


def plot_goal_distance(path: str | os.PathLike, d: torch.Tensor, use: torch.Tensor, xlim: int, title: str = "") -> None:
    """Goal distance over time of the first 6 episodes, a red dot wherever the base acted.

    Args:
        path (path-like): the PNG file.
        d (torch.Tensor): goal distances ``[N, T + 1]``.
        use (torch.Tensor): whether the base acted, ``[N, T]`` bool.
        xlim (int): the last step shown.
        title (str): the title. Defaults to none.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "goal_distance.png"
        >>> plot_goal_distance(path, torch.rand(2, 5), torch.rand(2, 4) > 0.5, 4)
        >>> path.read_bytes()[:4]
        b'\\x89PNG'
    """
    from matplotlib.figure import Figure  # the object API: no backend is chosen for the caller

    fig = Figure(figsize=(6, 3.5))
    ax = fig.subplots()
    for i in range(min(6, d.shape[0])):
        t = torch.arange(d.shape[1] - 1)
        ax.plot(t, d[i, :-1], lw=0.8, color="C0", alpha=0.7)
        ax.scatter(t[use[i]], d[i, :-1][use[i]], s=6, color="C3", zorder=3)
    ax.scatter([], [], s=6, color="C3", label="base acted")
    ax.plot([], [], color="C0", label="goal distance (6 episodes)")
    ax.set_xlim(0, xlim)
    ax.set_xlabel("step")
    ax.set_ylabel(r"$d_G(s_t)$")
    ax.set_title(title, fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def plot_base_count(path: str | os.PathLike, counts: Sequence[int], relax: RelaxSchedule, label: str) -> None:
    """Histogram of the base actions per episode against ``relax.total()``.

    Args:
        path (path-like): the PNG file.
        counts (sequence of int): base actions per episode.
        relax (RelaxSchedule): Multi-CALF's schedule.
        label (str): which run, in the axis label.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "base_count.png"
        >>> plot_base_count(path, [1, 3, 2], GeometricRelax(0.8, 0.9), "guard off")
        >>> path.read_bytes()[:4]
        b'\\x89PNG'
    """
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 3.5))
    ax = fig.subplots()
    ax.hist(counts, bins=30, alpha=0.8)
    ax.axvline(relax.total(), color="r", ls="--", label=f"relax.total() = {relax.total():.0f}")
    ax.set_xlabel(f"base actions per episode ({label})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def _plot_cdf(path: Path, cdf_rows: list[dict[str, Any]]) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5, 3.5))
    ax = fig.subplots()
    ms = [r["t"] for r in cdf_rows]
    ax.plot(ms, [r["observed"] for r in cdf_rows], "o-", label=r"observed $P(T \leq t\,\tau_f)$")
    ax.plot(ms, [r["bound"] for r in cdf_rows], "s--", label="Corollary 1 lower bound")
    ax.set_xlabel(r"$t$ (multiples of $\tau_f$)")
    ax.set_ylim(0, 1.05)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def verify_linear(cfg: DictConfig, out: str | os.PathLike) -> tuple[dict[str, Any], str]:
    """Runs the base alone, the alternative alone and Multi-CALF with ``monotone_guard`` off and on on the linear
    system; checks Theorem 2's overshoot bound and Corollary 1's reaching-time bound (guard on) and the
    no-base-action survival behind both (guard off).

    Writes ``report.json`` and ``report.md`` to ``out``, and with ``output.figures`` ``goal_distance.png``,
    ``reaching_time_cdf.png`` and ``base_count.png``.

    Args:
        cfg (DictConfig): the ``studies/guarantees/conf/verify_guarantees.yaml`` config.
        out (path-like): the report folder.

    Returns:
        ``(report, markdown)``.

    Examples:
        >>> import tempfile
        >>> from omegaconf import OmegaConf
        >>> from studies.guarantees.checks import CONFIG
        >>> cfg = OmegaConf.load(CONFIG)
        >>> cfg.env.num_envs, cfg.env.horizon, cfg.output.figures = 8, 300, False
        >>> report, md = verify_linear(cfg, tempfile.mkdtemp())
        >>> [r["reached_G"] for r in report["results"].values()], report["overshoot"]["violations"]
        ([0, 8, 8, 8], 0)
        >>> all(row["observed"] >= row["bound"] for row in report["corollary1"])
        True
    """
    out = Path(out)
    lqr, base, alt, cert = linear_components(cfg)
    relax = GeometricRelax(cfg.multicalf.p_relax, cfg.multicalf.decay)
    results, distances = {}, {}
    for name, policy, primer, guard in [
        ("base alone", base[0], None, None),
        ("alternative alone", alt[0], None, None),
        ("Multi-CALF (guard off)", False, True, False),
        ("Multi-CALF (guard on)", False, True, True),
    ]:
        if guard is not None:
            policy = guarded_multicalf(cfg, base, alt, relax, guard)
            primer = policy.make_tensordict_primer()
        ro = linear_rollout(cfg, policy, primer)
        results[name], distances[name] = goal_summary(name, ro, cfg, relax if guard is not None else None)
        if guard:
            use_guarded = ro["multicalf", "use_base"].squeeze(-1)
            x0 = ro["observation"][:, 0]

    # Theorem 2 / Corollary 1 with the guard on: per-episode d_max, delta and tau_f in closed form
    d_max = d_max_guarded(cfg, lqr.A, lqr.B, lqr.K, x0)
    delta = torch.tensor([float(cert.betas(float(dm)).max()) for dm in d_max])
    tau_f = torch.tensor([cert.tau_f(float(dm), cfg.check.d_star) for dm in d_max])
    guarded = results["Multi-CALF (guard on)"]
    T = torch.tensor(guarded["reaching_time_d_star"])
    ratio = torch.where(T >= 0, T.double() / tau_f.double(), torch.full_like(T, -1, dtype=torch.float64))
    cdf_rows = []
    for m in range(1, cfg.check.multiples + 1):
        observed = float(((ratio >= 0) & (ratio <= m)).double().mean())
        cdf_rows.append(
            {"t": m, "observed": observed, "bound": relax.corollary1_bound(m), "survival": relax.survival(m)}
        )
    # the mechanism behind both bounds, where it is tight: P(no base action from step t on) >= prod_{k>=t}(1 - rho_k)
    last = torch.tensor(results["Multi-CALF (guard off)"]["last_base_step"])
    horizon = cfg.env.horizon
    grid = sorted({0, 1, 2, 5, 10, 20, 50, 100, 200, 300, 500} & set(range(horizon)))
    survival_rows = [
        {"t": t, "observed": float((last < t).double().mean()), "survival": relax.survival(t)} for t in grid
    ]
    max_d = torch.tensor(guarded["max_distance"])
    overshoot = {
        "violations": int((max_d > delta + 1e-5).sum()),
        "max_ratio": float((max_d / delta.clamp_min(1e-12)).max()),
        "mean_ratio": float((max_d / delta.clamp_min(1e-12)).mean()),
        "tau_f_min": int(tau_f.min()),
        "tau_f_max": int(tau_f.max()),
    }
    report: dict[str, Any] = {
        "results": scalar_summaries(results),
        "corollary1": cdf_rows,
        "no_base_after": survival_rows,
        "overshoot": overshoot,
        "relax_total": relax.total(),
    }
    atomic_write((out / "report.json"), json.dumps(report, indent=2))
    lines = [
        "| policy | reached G | rate | 95% Clopper-Pearson | mean max d_G | base actions mean / p99 / max "
        "| last base step (max) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in report["results"].values():
        extra = (
            f"{r['base_count_mean']:.1f} / {r['base_count_p99']:.0f} / {r['base_count_max']}"
            if "base_count_mean" in r
            else "-"
        )
        last_step = str(r.get("last_base_step_max", "-"))
        lines.append(
            f"| {r['policy']} | {r['reached_G']}/{r['episodes']} | {r['rate']:.3f} | "
            f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}] | {r['max_distance_mean']:.3f} | {extra} | {last_step} |"
        )
    lines += [
        "",
        f"relax.total() = {relax.total():.1f}",
        "",
        "| t | observed P(T <= t tau_f) | prod_{k>=t}(1 - rho_k) | Corollary 1 bound |",
        "|---|---|---|---|",
    ]
    lines += [f"| {r['t']} | {r['observed']:.3f} | {r['survival']:.3f} | {r['bound']:.3f} |" for r in cdf_rows]
    lines += [
        "",
        "| t | observed P(no base action at or after t), guard off | prod_{k>=t}(1 - rho_k) |",
        "|---|---|---|",
    ]
    lines += [f"| {r['t']} | {r['observed']:.3f} | {r['survival']:.3f} |" for r in survival_rows]
    lines += [
        "",
        f"Overshoot (guard on): max_t d_G vs delta(d0): {overshoot['violations']} violations in "
        f"{len(max_d)} episodes; max d/delta = {overshoot['max_ratio']:.3f}, mean {overshoot['mean_ratio']:.3f}; "
        f"tau_f ranges {overshoot['tau_f_min']}..{overshoot['tau_f_max']} steps.",
    ]
    md = "\n".join(lines) + "\n"
    atomic_write((out / "report.md"), md)
    if cfg.output.figures:
        plot_goal_distance(out / "goal_distance.png", distances["Multi-CALF (guard on)"], use_guarded, 200)
        _plot_cdf(out / "reaching_time_cdf.png", cdf_rows)
        plot_base_count(out / "base_count.png", results["Multi-CALF (guard off)"]["base_count"], relax, "guard off")
    return report, md


def verify_pendulum(cfg: DictConfig, out: str | os.PathLike, root: str | os.PathLike) -> tuple[dict[str, Any], str]:
    """Runs the alternative alone, each base of ``pendulum.bases`` alone and Multi-CALF with each base, guard off
    and on, on ``Pendulum-v1``: goal-reaching rates, reaching times, base-action counts and the return over
    Gymnasium's own 200-step episode.

    Writes ``report.json`` and ``report.md`` to ``out``, and with ``output.figures`` ``goal_distance_<base>.png``
    and ``base_count_<base>.png`` per Multi-CALF run (``_guard`` appended with the guard on).

    Args:
        cfg (DictConfig): the ``studies/guarantees/conf/verify_guarantees.yaml`` config.
        out (path-like): the report folder.
        root (path-like): the folder the config's paths are relative to (the repository).

    Returns:
        ``(report, markdown)``.

    Examples:
        >>> import tempfile
        >>> from omegaconf import OmegaConf
        >>> from studies.guarantees.checks import CONFIG
        >>> root = Path(CONFIG).parents[3]   # the repository
        >>> cfg = OmegaConf.load(CONFIG)
        >>> cfg.pendulum.bases, cfg.pendulum.num_envs, cfg.pendulum.horizon, cfg.output.figures = ["bad"], 2, 20, False
        >>> report, md = verify_pendulum(cfg, tempfile.mkdtemp(), root)
        >>> list(report["results"])
        ['alternative alone', 'bad base alone', 'Multi-CALF, bad base (guard off)', 'Multi-CALF, bad base (guard on)']
        >>> md.splitlines()[-1]
        'relax.total() = 80.0'
    """
    out = Path(out)
    pc = cfg.pendulum
    alt = (EnergySwingUpController(), load_value(resolve(pc.value, root)))
    relax = GeometricRelax(cfg.multicalf.p_relax, cfg.multicalf.decay)
    goal = BoxGoalDistance(list(pc.goal_center), list(pc.goal_half_widths))
    runs: list[tuple[str, Any, bool | None, str]] = [("alternative alone", alt[0], None, "")]
    for label, base in pendulum_bases(cfg, root).items():  # (report name, policy, guard, figure-file suffix)
        runs.append((f"{label} base alone", base[0], None, ""))
        for on in (False, True):
            name = f"Multi-CALF, {label} base (guard {'on' if on else 'off'})"
            runs.append((name, guarded_multicalf(cfg, base, alt, relax, on), on, label.lower() + ("_guard" * on)))
    results = {}
    for name, policy, guard, slug in runs:
        ro = pendulum_rollout(cfg, policy, goal, None if guard is None else policy.make_tensordict_primer())
        summary, d = goal_summary(name, ro, cfg, relax if guard is not None else None)
        if guard is not None and cfg.output.figures:
            plot_goal_distance(out / f"goal_distance_{slug}.png", d, ro["multicalf", "use_base"].squeeze(-1), 200, name)
            plot_base_count(out / f"base_count_{slug}.png", summary["base_count"], relax, name)
        # the return over Gymnasium's own 200-step episode, comparable with published Pendulum-v1 scores
        ret = ro["next", "reward"][:, : min(200, pc.horizon)].sum((1, 2)).double()
        summary.update(return_200_mean=float(ret.mean()), return_200_std=float(ret.std()))
        results[name] = summary
    report: dict[str, Any] = {
        "task": "pendulum",
        "relax_total": relax.total(),
        "results": scalar_summaries(results),
    }
    for v in report["results"].values():
        times = torch.tensor(results[v["policy"]]["reaching_time_d_star"])
        v["reaching_time_median"] = float(times[times >= 0].double().median()) if (times >= 0).any() else -1.0
        v["reaching_time_max"] = int(times.max())
    atomic_write((out / "report.json"), json.dumps(report, indent=2))
    lines = [
        "| policy | reached G | rate | 95% Clopper-Pearson | reaching time median / max | base actions mean / max "
        "| return, first 200 steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in report["results"].values():
        extra = f"{r['base_count_mean']:.1f} / {r['base_count_max']}" if "base_count_mean" in r else "-"
        lines.append(
            f"| {r['policy']} | {r['reached_G']}/{r['episodes']} | {r['rate']:.3f} | [{r['ci_low']:.3f}, "
            f"{r['ci_high']:.3f}] | {r['reaching_time_median']:.0f} / {r['reaching_time_max']} | {extra} "
            f"| {r['return_200_mean']:.1f} +/- {r['return_200_std']:.1f} |"
        )
    md = "\n".join([*lines, "", f"relax.total() = {relax.total():.1f}"]) + "\n"
    atomic_write((out / "report.md"), md)
    return report, md
