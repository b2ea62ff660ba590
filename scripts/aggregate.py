"""Collect a Hydra multirun folder of ``scripts/evaluate.py`` jobs into tables and heatmaps.

Run ``python scripts/aggregate.py multirun/evaluate/<date>`` (options: ``--out DIR``,
``--replicate-keys KEY [KEY ...]``).

Each job's settings are the overrides it actually ran with (``.hydra/overrides.yaml``), shown with
the values resolved in its config (``.hydra/config.yaml``): ``multicalf.decay``, ``p_relax``, ``nu``
and ``improvement`` always, and every other key whose value differs between jobs. Jobs are grouped
by all of these except the replicate keys (any key whose last component is ``seed``, e.g.
``multicalf.seed=0,1,2``, and those given with ``--replicate-keys``): each group is one setting, with
the mean return over its replicates and a 95% Student-t interval across them (over the episodes of
the job, by bootstrap, when a setting has a single job).

Every job of the sweep is listed: finished ones with their Multi-CALF return, failed ones with their
error, jobs that left no ``results.json`` and, for Hydra's basic sweeper, jobs of the sweep that left no
folder at all (from ``multirun.yaml``). If any job failed or left no result, the tables are still
written and the script exits with status 1, naming those jobs. The outputs (``sweep.md``,
``sweep.csv`` (one row per setting), ``jobs.csv`` (one row per job), ``sweep.json``, ``heatmap_*.png``)
are rewritten from scratch, so running it twice gives the same files.

A sweep over pairs (``agents.base`` and ``agents.alt`` swept, e.g. ``+sweep=pairs``) also gets the map:
``pairs.md`` / ``pairs.csv`` (per cell: Multi-CALF minus the better component with its paired CI, the
return gap and each component's fall rate), ``pairs_heatmap_*.png`` (one per role assignment,
``agents.swap``) and ``pairs_scatter.png`` (the gain against the gap and against the fall rates); see
:func:`torchrl_multicalf.experiments.pair_map.write_pair_map`.
"""

from __future__ import annotations

import argparse
import csv
import itertools
import json
import math
import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf

from torchrl_multicalf.experiments.pair_map import PAIR_KEYS, write_pair_map
from torchrl_multicalf.experiments.stats import mean_ci

#: Shown for every job, swept or not: the resolved values, never "default".
PARAMS = ("multicalf.decay", "multicalf.p_relax", "multicalf.nu", "multicalf.improvement")
#: The heatmap axes (rows, columns).
AXES = ("multicalf.decay", "multicalf.p_relax")
LEVEL = 0.95


def is_replicate_key(key: str, extra: Sequence[str] = ()) -> bool:
    """Seeds (any key whose last component is ``seed``) and the ``--replicate-keys`` are replicates."""
    return key.rsplit(".", 1)[-1] == "seed" or key in extra


def parse_overrides(overrides: Sequence[str]) -> dict[str, str]:
    """``{key: value}`` of a job's task overrides, as Hydra parses them (``+``/``++`` prefixes dropped)."""
    parser = OverridesParser.create()
    parsed = {}
    for override in parser.parse_overrides(list(overrides)):
        if not override.is_delete():
            parsed[override.key_or_group] = override.get_value_element_as_str()
    return parsed


def resolved(config: Any, key: str, fallback: str | None) -> Any:
    """The value ``key`` had in the job's composed config (a config group choice: its override value)."""
    if config is None:
        return fallback
    value = OmegaConf.select(config, key, default=None, throw_on_missing=False)
    if value is None:
        return fallback
    if OmegaConf.is_config(value):
        return json.dumps(OmegaConf.to_container(value, resolve=True))
    return value


def expected_jobs(root: Path) -> tuple[list[list[str]] | None, str]:
    """The overrides of every job of the sweep, from ``multirun.yaml``, or ``None`` and why they cannot be known.

    Only for Hydra's basic sweeper, whose job ``i`` gets the ``i``-th combination of the sweep. The reason is
    printed with the tables: without the list, a job that never started cannot be named.
    """
    path = root / "multirun.yaml"
    if not path.is_file():
        return None, "no multirun.yaml"
    hydra = OmegaConf.select(OmegaConf.load(path), "hydra", default=None)
    if hydra is None:
        return None, "multirun.yaml has no hydra section"
    sweeper = str(OmegaConf.select(hydra, "sweeper._target_", default=""))
    if not sweeper.endswith("BasicSweeper"):
        return None, f"the sweeper {sweeper or '(unknown)'} does not enumerate its jobs in multirun.yaml"
    params = OmegaConf.select(hydra, "sweeper.params", default=None) or {}
    arguments = [f"{k}={v}" for k, v in params.items()]
    arguments += list(OmegaConf.select(hydra, "overrides.task", default=None) or [])
    try:
        overrides = OverridesParser.create().parse_overrides(arguments)
        axes: dict[str, list[str]] = {}
        for o in overrides:
            key = o.get_key_element()
            if o.is_sweep_override():
                axes[key] = [f"{key}={v}" for v in o.sweep_string_iterator()]
            else:
                axes[key] = [f"{key}={o.get_value_element_as_str()}"]
    except HydraException as err:  # e.g. a glob over config groups (needs the app's config loader), an interval
        return None, f"the sweep's overrides cannot be enumerated here ({err})"
    return [list(combo) for combo in itertools.product(*axes.values())], ""


def unstarted_config(root: Path, overrides: Sequence[str]) -> Any:
    """What a job that never ran would have resolved: the sweep's config with the job's overrides applied."""
    config = OmegaConf.load(root / "multirun.yaml")
    if isinstance(config, DictConfig):
        config.pop("hydra", None)
    for override in OverridesParser.create().parse_overrides(list(overrides)):
        key = override.key_or_group
        if not override.is_delete() and OmegaConf.select(config, key, default=None) is not None:
            OmegaConf.update(config, key, override.value(), force_add=True)
    return config


def read_job(job: Path) -> dict[str, Any]:
    """One job folder: its overrides, resolved config, status and Multi-CALF results."""
    hydra_dir = job / ".hydra"
    overrides_file, config_file, hydra_file = (hydra_dir / f for f in ("overrides.yaml", "config.yaml", "hydra.yaml"))
    overrides = yaml.safe_load(overrides_file.read_text()) if overrides_file.is_file() else []
    config = OmegaConf.load(config_file) if config_file.is_file() else None
    num = OmegaConf.select(OmegaConf.load(hydra_file), "hydra.job.num") if hydra_file.is_file() else None
    if num is None and job.name.isdigit():
        num = int(job.name)
    row: dict[str, Any] = {
        "job": job.name,
        "num": num,
        "overrides": " ".join(overrides),
        "_overrides": parse_overrides(overrides),
        "_config": config,
    }
    results, error = job / "results.json", job / "error.txt"
    data, mc = None, None
    if results.is_file():
        try:
            data = json.loads(results.read_text())
            mc = next(r for r in data["rows"] if r["policy"] == "Multi-CALF")
        except (ValueError, KeyError, TypeError, StopIteration) as err:  # a truncated or foreign file
            reason = "no Multi-CALF row" if isinstance(err, StopIteration) else f"{type(err).__name__}: {err}"
            row.update(status="failed", error=f"results.json unreadable ({reason})")
            return row
    if data is not None and mc is not None:
        row.update(
            status="ok",
            mean_return=mc["mean_return"],
            std_return=mc["std_return"],
            ci_low=mc["ci_low"],
            ci_high=mc["ci_high"],
            episodes=mc["episodes"],
            base_count_mean=data["base_count_mean"],
            relax_total=data["relax_total"],
            error="",
        )
        singles = [r for r in data["rows"] if r["policy"] != "Multi-CALF"]
        pair = data.get("pair", {})
        for role, name in (("base", pair.get("base_policy")), ("alt", pair.get("alt_policy"))):
            single = next((r for r in singles if r["policy"] == name), None)
            if single is not None:
                row[f"{role}_mean_return"] = single["mean_return"]
                row[f"{role}_fall_rate"] = single.get("fall_rate")
        best = data.get("comparison")
        if best is not None and "ci_low" in best:
            row.update(
                better=best["against"],
                gain=best["mean_difference"],
                gain_ci_low=best["ci_low"],
                gain_ci_high=best["ci_high"],
                gain_p=best["p_value"],
                verdict=best["verdict"],
            )
    elif error.is_file():
        row.update(status="failed", error=error.read_text().strip())
    else:
        row.update(status="no result", error="the job left no results.json (crashed, killed or still running)")
    return row


def job_dirs(root: Path) -> list[Path]:
    jobs = [p for p in root.iterdir() if p.is_dir() and (p / ".hydra").is_dir()]
    return sorted(jobs, key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name))


def _hashable(value: Any) -> Any:
    return value if isinstance(value, (str, int, float, bool, type(None))) else json.dumps(value)


@dataclass
class Sweep:
    """What :func:`aggregate` found: one row per job, one per setting, and the jobs that did not finish."""

    jobs: list[dict[str, Any]]
    groups: list[dict[str, Any]]
    columns: list[str]
    replicate_keys: list[str]
    fixed: dict[str, Any] = field(default_factory=dict)
    unlisted: str = ""  # why the jobs of the sweep could not be enumerated (unstarted jobs then go unnamed)

    @property
    def problems(self) -> list[dict[str, Any]]:
        return [j for j in self.jobs if j["status"] != "ok"]


def collect(root: Path, replicate_keys: Sequence[str] = ()) -> Sweep:
    """Reads every job under ``root`` and groups them by setting (all swept keys but the replicates)."""
    jobs = [read_job(job) for job in job_dirs(root)]
    expected, unlisted = expected_jobs(root)
    if expected is not None:
        seen = {j["num"] for j in jobs}
        for num, overrides in enumerate(expected):
            if num not in seen:
                jobs.append(
                    {
                        "job": "",
                        "num": num,
                        "overrides": " ".join(overrides),
                        "_overrides": parse_overrides(overrides),
                        "_config": unstarted_config(root, overrides),
                        "status": "not started",
                        "error": "job of the sweep (multirun.yaml) without a folder",
                    }
                )
        jobs.sort(key=lambda j: (j["num"] is None, j["num"] if j["num"] is not None else 0, j["job"]))
    if not jobs:
        raise ValueError(f"no Hydra job folders (with .hydra/) under {str(root)!r}.")

    keys = list(PARAMS) + sorted({k for j in jobs for k in j["_overrides"]} - set(PARAMS))
    for j in jobs:
        for k in keys:
            j[k] = resolved(j["_config"], k, j["_overrides"].get(k))
    varying = [k for k in keys if len({_hashable(j[k]) for j in jobs}) > 1]
    replicates = [k for k in varying if is_replicate_key(k, replicate_keys)]
    columns = [k for k in keys if k in PARAMS or (k in varying and k not in replicates)]
    fixed = {k: jobs[0][k] for k in keys if k not in varying and k not in PARAMS}

    groups: dict[tuple, list[dict]] = {}
    for j in jobs:
        groups.setdefault(tuple(_hashable(j[k]) for k in columns), []).append(j)
    return Sweep(
        jobs=jobs,
        groups=[summarize_group(members, columns, replicates) for members in groups.values()],
        columns=columns,
        replicate_keys=replicates,
        fixed=fixed,
        unlisted=unlisted,
    )


def summarize_group(members: list[dict], columns: list[str], replicates: list[str]) -> dict[str, Any]:
    """Mean over the finished replicates of one setting, with a t interval across them."""
    ok = [j for j in members if j["status"] == "ok"]
    row: dict[str, Any] = {k: members[0][k] for k in columns}
    row.update(jobs=len(members), n=len(ok))
    row["replicates"] = "; ".join(" ".join(f"{k}={j[k]}" for k in replicates) for j in ok)
    returns = [float(j["mean_return"]) for j in ok]
    row["mean_return"] = sum(returns) / len(returns) if ok else None
    if len(ok) >= 2:
        row["ci_low"], row["ci_high"] = mean_ci(returns, level=LEVEL)
        row["ci_over"] = f"{len(ok)} replicates"
    elif ok:
        row["ci_low"], row["ci_high"] = ok[0]["ci_low"], ok[0]["ci_high"]
        row["ci_over"] = f"{ok[0]['episodes']} episodes"
    else:
        row["ci_low"] = row["ci_high"] = None
        row["ci_over"] = ""
    row["base_count_mean"] = sum(j["base_count_mean"] for j in ok) / len(ok) if ok else None
    row["relax_total"] = ok[0]["relax_total"] if ok else None
    bad = len(members) - len(ok)
    row["status"] = "ok" if not bad else f"{bad} of {len(members)} jobs failed or left no result"
    return row


def _fmt(value: Any, digits: int = 1) -> str:
    if value is None:
        return ""
    if isinstance(value, float) and not isinstance(value, bool):
        return f"{value:.{digits}f}" if math.isfinite(value) else str(value)
    return str(value)


def _value(value: Any) -> str:
    """A setting as the job used it: ``0.99``, ``relative``, ``True``."""
    return "" if value is None else str(value)


def _short(key: str) -> str:
    return key.removeprefix("multicalf.")


def write_markdown(sweep: Sweep, path: Path) -> None:
    cols = sweep.columns
    level = round(100 * LEVEL)
    lines = []
    if sweep.replicate_keys:
        lines += [f"Replicates: {', '.join(sweep.replicate_keys)} (mean and {level}% t interval across them).", ""]
    head = [*map(_short, cols), "n", "mean return", f"{level}% CI", "CI over", "base actions / episode"]
    head += ["relax.total()", "status"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for g in sweep.groups:
        ci = f"[{_fmt(g['ci_low'])}, {_fmt(g['ci_high'])}]" if g["ci_low"] is not None else ""
        cells = [*(_value(g[k]) for k in cols), f"{g['n']}/{g['jobs']}", _fmt(g["mean_return"]), ci, g["ci_over"]]
        cells += [_fmt(g["base_count_mean"], 2), _fmt(g["relax_total"], 2), g["status"]]
        lines.append("| " + " | ".join(cells) + " |")
    lines += ["", "Jobs:", ""]
    head = ["job", "overrides", "status", "mean return", f"{level}% bootstrap CI", "episodes", "error"]
    lines += ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for j in sweep.jobs:
        ci = f"[{_fmt(j['ci_low'])}, {_fmt(j['ci_high'])}]" if j["status"] == "ok" else ""
        cells = [j["job"] or f"({j['num']})", f"`{j['overrides']}`" if j["overrides"] else "", j["status"]]
        cells += [_fmt(j.get("mean_return")), ci, _fmt(j.get("episodes")), j["error"].replace("|", "\\|")]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    if sweep.fixed:
        lines += ["Same in every job: " + ", ".join(f"`{k}={_value(v)}`" for k, v in sweep.fixed.items()) + ".", ""]
    n, bad = len(sweep.jobs), len(sweep.problems)
    lines.append(f"{n - bad} of {n} jobs finished; {bad} failed or left no result.")
    if sweep.unlisted:
        lines.append(f"Jobs that never started cannot be listed: {sweep.unlisted}.")
    path.write_text("\n".join(lines) + "\n")


def public(row: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in row.items() if not k.startswith("_")}


def write_csv(rows: list[dict[str, Any]], first: list[str], path: Path) -> None:
    fields = first + sorted({k for r in rows for k in r} - set(first))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def write_heatmaps(sweep: Sweep, out: Path) -> list[Path]:
    """One heatmap of the mean return over lambda x p_relax per value of the other setting keys."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    others = [k for k in sweep.columns if k not in AXES]
    shown = [k for k in others if k == "multicalf.nu" or len({_hashable(g[k]) for g in sweep.groups}) > 1]
    panels: dict[tuple, list[dict]] = {}
    for g in sweep.groups:
        if g[AXES[0]] is not None and g[AXES[1]] is not None:
            panels.setdefault(tuple(_hashable(g[k]) for k in others), []).append(g)
    written = []
    for sub in panels.values():
        label = ", ".join(f"{_short(k)}={_value(sub[0][k])}" for k in shown)
        decays = sorted({float(g[AXES[0]]) for g in sub})
        ps = sorted({float(g[AXES[1]]) for g in sub})
        grid = np.full((len(decays), len(ps)), np.nan)
        count = np.zeros((len(decays), len(ps)), dtype=int)
        for g in sub:
            i, j = decays.index(float(g[AXES[0]])), ps.index(float(g[AXES[1]]))
            grid[i, j] = np.nan if g["mean_return"] is None else g["mean_return"]
            count[i, j] = g["n"]
        fig, ax = plt.subplots(figsize=(1.2 * len(ps) + 2, 1.0 * len(decays) + 1.5))
        im = ax.imshow(grid, cmap="viridis", aspect="auto")
        for i, j in itertools.product(range(len(decays)), range(len(ps))):
            text = "failed" if np.isnan(grid[i, j]) else f"{grid[i, j]:.0f}"
            if sweep.replicate_keys and not np.isnan(grid[i, j]):
                text += f"\nn={count[i, j]}"
            ax.text(j, i, text, ha="center", va="center", color="w", fontsize=8)
        ax.set_xticks(range(len(ps)), [str(p) for p in ps])
        ax.set_yticks(range(len(decays)), [str(d) for d in decays])
        ax.set_xlabel("p_relax")
        ax.set_ylabel("lambda (decay)")
        ax.set_title(f"Multi-CALF mean return, {label}" if label else "Multi-CALF mean return")
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        name = "_".join(f"{_short(k)}={_value(sub[0][k])}" for k in shown) or "all"
        path = out / f"heatmap_{name.replace('/', '-')}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


def aggregate(root: Path, out: Path | None = None, *, replicate_keys: Sequence[str] = ()) -> Sweep:
    """Aggregates the jobs under ``root`` into ``out`` (default ``root``); returns what it found."""
    if not root.is_dir():
        raise FileNotFoundError(f"multirun folder {str(root)!r} does not exist.")
    out = out or root
    out.mkdir(parents=True, exist_ok=True)
    sweep = collect(root, replicate_keys)
    for old in out.glob("heatmap_*.png"):
        old.unlink()
    write_markdown(sweep, out / "sweep.md")
    write_csv([public(g) for g in sweep.groups], sweep.columns, out / "sweep.csv")
    write_csv([public(j) for j in sweep.jobs], ["job", "num", "overrides", *sweep.columns], out / "jobs.csv")
    summary = {
        "columns": sweep.columns,
        "replicate_keys": sweep.replicate_keys,
        "fixed": sweep.fixed,
        "groups": [public(g) for g in sweep.groups],
        "jobs": [public(j) for j in sweep.jobs],
    }
    (out / "sweep.json").write_text(json.dumps(summary, indent=2, sort_keys=True))
    for old in (*out.glob("pairs_*.png"), out / "pairs.md", out / "pairs.csv"):
        old.unlink(missing_ok=True)
    if any(k in sweep.columns for k in PAIR_KEYS[:2]):  # a sweep over pairs: the map instead of lambda x p_relax
        write_pair_map([public(j) for j in sweep.jobs if j["status"] == "ok"], out)
    else:
        write_heatmaps(sweep, out)
    return sweep


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: the multirun folder)")
    parser.add_argument(
        "--replicate-keys",
        nargs="+",
        default=[],
        metavar="KEY",
        help="more keys whose values are replicates of one setting (keys ending in 'seed' always are)",
    )
    args = parser.parse_args(argv)
    sweep = aggregate(args.multirun_dir, args.out, replicate_keys=args.replicate_keys)
    print((args.out or args.multirun_dir).joinpath("sweep.md").read_text())
    if sweep.problems:
        lines = [f"error: {len(sweep.problems)} of {len(sweep.jobs)} jobs failed or left no result:"]
        for j in sweep.problems:
            name = f"job {j['job']}" if j["job"] else f"job #{j['num']}"
            lines.append(f"  {name} ({j['overrides']}): {j['status']}: {j['error']}")
        if sweep.unlisted:
            lines.append(f"  jobs that never started cannot be listed: {sweep.unlisted}")
        print("\n".join(lines), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
