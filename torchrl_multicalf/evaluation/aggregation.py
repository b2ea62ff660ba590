"""Aggregation of a Hydra multirun folder of ``scripts/evaluate.py`` jobs: one row per job, one per setting.

Each job's settings are the overrides it actually ran with (``.hydra/overrides.yaml``), shown with the values
resolved in its config (``.hydra/config.yaml``): :data:`PARAMS` always, and every other key whose value differs
between jobs. Jobs are grouped by all of these except the replicate keys (:func:`is_replicate_key`): each group is
one setting, with the mean return over its replicates and a 95% Student-t interval across them (over the episodes
of the job, by bootstrap, when a setting has a single job). Every job of the sweep is listed, finished or not
(:func:`collect`); :func:`aggregate` writes the tables and heatmaps, and the map over pairs
(``torchrl_multicalf.evaluation.pair_map.write_pair_map``) for a sweep over pairs.
``scripts/aggregate.py`` is its command line.
"""

from __future__ import annotations

import csv
import itertools
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf

from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.evaluation.pair_map import PAIR_KEYS, write_pair_map
from torchrl_multicalf.evaluation.stats import mean_ci

__all__ = [
    "AXES",
    "LEVEL",
    "PARAMS",
    "Sweep",
    "aggregate",
    "collect",
    "expected_jobs",
    "is_replicate_key",
    "job_dirs",
    "parse_overrides",
    "problem_report",
    "public",
    "read_job",
    "resolved",
    "summarize_group",
    "unstarted_config",
    "write_csv",
    "write_heatmaps",
    "write_markdown",
]

#: The keys shown for every job, swept or not, with the values the job resolved (never "default").
PARAMS = ("multicalf.decay", "multicalf.p_relax", "multicalf.nu", "multicalf.improvement")
#: The heatmap axes (rows, columns).
AXES = ("multicalf.decay", "multicalf.p_relax")
#: The confidence level of every interval in the tables.
LEVEL = 0.95


def is_replicate_key(key: str, extra: Sequence[str] = ()) -> bool:
    """Seeds (any key whose last component is ``seed``) and the keys in ``extra`` are replicates of one setting.

    Args:
        key (str): a dotted config key.
        extra (sequence of str): more replicate keys (``scripts/aggregate.py --replicate-keys``). Defaults to none.

    Examples:
        >>> is_replicate_key("multicalf.seed"), is_replicate_key("env.seed"), is_replicate_key("agents.base")
        (True, True, False)
        >>> is_replicate_key("agents.base", ["agents.base"])
        True
    """
    return key.rsplit(".", 1)[-1] == "seed" or key in extra


def parse_overrides(overrides: Sequence[str]) -> dict[str, str]:
    """``{key: value}`` of a job's task overrides, as Hydra parses them (``+``/``++`` prefixes dropped).

    Deletions (``~key``) are left out.

    Examples:
        >>> parse_overrides(["multicalf.decay=0.9", "+sweep=pairs", "~agents.swap"])
        {'multicalf.decay': '0.9', 'sweep': 'pairs'}
    """
    parser = OverridesParser.create()
    parsed = {}
    for override in parser.parse_overrides(list(overrides)):
        if not override.is_delete():
            parsed[override.key_or_group] = override.get_value_element_as_str()
    return parsed


def resolved(config: Any, key: str, fallback: str | None) -> Any:
    """The value ``key`` had in the job's composed config (a config group choice: its override value).

    Args:
        config (DictConfig or None): the job's composed config; ``None`` when the job left none.
        key (str): a dotted key.
        fallback (str or None): returned when the config has no value there (the override's value).

    Examples:
        >>> config = OmegaConf.create({"multicalf": {"nu": 0.01, "relax": {"p": 0.8}}})
        >>> resolved(config, "multicalf.nu", None), resolved(config, "multicalf.relax", None)
        (0.01, '{"p": 0.8}')
        >>> resolved(config, "sweep", "pairs"), resolved(None, "multicalf.nu", "0.1")
        ('pairs', '0.1')
    """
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

    Examples:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> expected_jobs(root)
        (None, 'no multirun.yaml')
        >>> sweeper = {"_target_": "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"}
        >>> task = ["multicalf.decay=0.5,0.9", "env.name=mock"]
        >>> OmegaConf.save({"hydra": {"sweeper": sweeper, "overrides": {"task": task}}}, root / "multirun.yaml")
        >>> expected_jobs(root)
        ([['multicalf.decay=0.5', 'env.name=mock'], ['multicalf.decay=0.9', 'env.name=mock']], '')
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
    """What a job that never ran would have resolved: the sweep's config with the job's overrides applied.

    Overrides of keys the sweep's config does not hold are skipped.

    Examples:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> OmegaConf.save({"multicalf": {"decay": 0.5}, "hydra": {"job": {}}}, root / "multirun.yaml")
        >>> OmegaConf.to_container(unstarted_config(root, ["multicalf.decay=0.9", "env.name=mock"]))
        {'multicalf': {'decay': 0.9}}
    """
    config = OmegaConf.load(root / "multirun.yaml")
    if isinstance(config, DictConfig):
        config.pop("hydra", None)
    for override in OverridesParser.create().parse_overrides(list(overrides)):
        key = override.key_or_group
        if not override.is_delete() and OmegaConf.select(config, key, default=None) is not None:
            OmegaConf.update(config, key, override.value(), force_add=True)
    return config


def read_job(job: Path) -> dict[str, Any]:
    """One job folder: its overrides, resolved config, status and Multi-CALF results.

    ``status`` is ``"ok"`` (a readable ``results.json`` with a Multi-CALF row), ``"failed"`` (an ``error.txt``, or
    an unreadable ``results.json``) or ``"no result"``; ``error`` says why. Keys starting with ``_`` (the parsed
    overrides, the config) are for :func:`collect` and left out of the files (:func:`public`).

    Examples:
        >>> import tempfile
        >>> job = Path(tempfile.mkdtemp()) / "0"
        >>> (job / ".hydra").mkdir(parents=True)
        >>> _ = (job / ".hydra" / "overrides.yaml").write_text("- multicalf.decay=0.9\\n")
        >>> row = read_job(job)
        >>> row["num"], row["overrides"], row["_overrides"], row["status"]
        (0, 'multicalf.decay=0.9', {'multicalf.decay': '0.9'}, 'no result')
        >>> mc = {"policy": "Multi-CALF", "mean_return": 5.0, "std_return": 1.0, "ci_low": 4.0, "ci_high": 6.0,
        ...       "episodes": 3}
        >>> data = {"rows": [mc], "base_count_mean": 2.0, "relax_total": 8.0}
        >>> _ = (job / "results.json").write_text(json.dumps(data))
        >>> row = read_job(job)
        >>> row["status"], row["mean_return"], row["episodes"], row["base_count_mean"]
        ('ok', 5.0, 3, 2.0)
    """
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
                **({"gain_margin": best["margin"]} if "margin" in best else {}),  # results.json since the margin
                verdict=best["verdict"],
            )
    elif error.is_file():
        row.update(status="failed", error=error.read_text().strip())
    else:
        row.update(status="no result", error="the job left no results.json (crashed, killed or still running)")
    return row


def job_dirs(root: Path) -> list[Path]:
    """The job folders under ``root`` (those with a ``.hydra/`` folder): numbered ones by number, then by name.

    Examples:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> for name in ("10", "2", "x"):
        ...     (root / name / ".hydra").mkdir(parents=True)
        >>> (root / "logs").mkdir()
        >>> [p.name for p in job_dirs(root)]
        ['2', '10', 'x']
    """
    jobs = [p for p in root.iterdir() if p.is_dir() and (p / ".hydra").is_dir()]
    return sorted(jobs, key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name))


def _hashable(value: Any) -> Any:
    return value if isinstance(value, (str, int, float, bool, type(None))) else json.dumps(value)


@dataclass
class Sweep:
    """What :func:`aggregate` found: one row per job, one per setting, and the jobs that did not finish.

    Attributes:
        jobs (list of dict): one row per job (:func:`read_job`, plus one per job of the sweep that never started),
            with the value of every column key.
        groups (list of dict): one row per setting (:func:`summarize_group`).
        columns (list of str): the keys that make a setting: :data:`PARAMS` and the other swept keys but the
            replicates.
        replicate_keys (list of str): the swept keys whose values are replicates.
        fixed (dict): the overridden keys with the same value in every job.
        unlisted (str): why the jobs of the sweep could not be enumerated (unstarted jobs then go unnamed).

    Examples:
        >>> sweep = Sweep(jobs=[{"status": "ok"}, {"status": "failed"}], groups=[], columns=[], replicate_keys=[])
        >>> sweep.problems
        [{'status': 'failed'}]
    """

    jobs: list[dict[str, Any]]
    groups: list[dict[str, Any]]
    columns: list[str]
    replicate_keys: list[str]
    fixed: dict[str, Any] = field(default_factory=dict)
    unlisted: str = ""  # why the jobs of the sweep could not be enumerated (unstarted jobs then go unnamed)

    @property
    def problems(self) -> list[dict[str, Any]]:
        """The jobs that did not finish (failed, without a result, or never started)."""
        return [j for j in self.jobs if j["status"] != "ok"]


def collect(root: Path, replicate_keys: Sequence[str] = ()) -> Sweep:
    """Reads every job under ``root`` and groups them by setting (all swept keys but the replicates).

    Args:
        root (Path): the multirun folder.
        replicate_keys (sequence of str): more keys whose values are replicates (:func:`is_replicate_key`).

    Raises:
        ValueError: no job folder under ``root``, and no job of the sweep listed in its ``multirun.yaml``.

    Examples:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> for num, value in enumerate([4.0, 6.0]):
        ...     (root / str(num) / ".hydra").mkdir(parents=True)
        ...     _ = (root / str(num) / ".hydra" / "overrides.yaml").write_text(f"- multicalf.seed={num}\\n")
        ...     mc = {"policy": "Multi-CALF", "mean_return": value, "std_return": 1.0, "ci_low": value - 1,
        ...           "ci_high": value + 1, "episodes": 3}
        ...     data = {"rows": [mc], "base_count_mean": 2.0, "relax_total": 8.0}
        ...     _ = (root / str(num) / "results.json").write_text(json.dumps(data))
        >>> sweep = collect(root)
        >>> sweep.replicate_keys, sweep.columns == list(PARAMS), [(g["n"], g["mean_return"]) for g in sweep.groups]
        (['multicalf.seed'], True, [(2, 5.0)])
    """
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
    """Mean over the finished replicates of one setting, with a t interval across them.

    With a single finished job the interval is that job's bootstrap interval over its episodes.

    Args:
        members (list of dict): the jobs of the setting.
        columns (list of str): the keys that make the setting (copied from the first job).
        replicates (list of str): the replicate keys (listed per finished job in ``replicates``).

    Examples:
        >>> ok = {"status": "ok", "decay": 0.9, "ci_low": 0.0, "ci_high": 0.0, "episodes": 3, "base_count_mean": 2.0,
        ...       "relax_total": 8.0}
        >>> members = [{**ok, "seed": 0, "mean_return": 4.0}, {**ok, "seed": 1, "mean_return": 6.0},
        ...            {"status": "failed", "decay": 0.9, "seed": 2}]
        >>> row = summarize_group(members, ["decay"], ["seed"])
        >>> row["decay"], row["n"], row["jobs"], row["mean_return"], row["ci_over"], row["replicates"]
        (0.9, 2, 3, 5.0, '2 replicates', 'seed=0; seed=1')
        >>> row["status"]
        '1 of 3 jobs failed or left no result'
    """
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
    """Writes ``sweep.md``: one line per setting, then one per job, the fixed keys and how many jobs finished.

    Examples:
        >>> import tempfile
        >>> job = {"job": "0", "num": 0, "overrides": "multicalf.decay=0.9", "status": "ok", "mean_return": 5.0,
        ...        "ci_low": 4.0, "ci_high": 6.0, "episodes": 3, "error": "", "multicalf.decay": 0.9,
        ...        "base_count_mean": 2.0, "relax_total": 8.0}
        >>> group = summarize_group([job], ["multicalf.decay"], [])
        >>> sweep = Sweep(jobs=[job], groups=[group], columns=["multicalf.decay"], replicate_keys=[])
        >>> path = Path(tempfile.mkdtemp()) / "sweep.md"
        >>> write_markdown(sweep, path)
        >>> print(path.read_text())
        | decay | n | mean return | 95% CI | CI over | base actions / episode | relax.total() | status |
        |---|---|---|---|---|---|---|---|
        | 0.9 | 1/1 | 5.0 | [4.0, 6.0] | 3 episodes | 2.00 | 8.00 | ok |
        <BLANKLINE>
        Jobs:
        <BLANKLINE>
        | job | overrides | status | mean return | 95% bootstrap CI | episodes | error |
        |---|---|---|---|---|---|---|
        | 0 | `multicalf.decay=0.9` | ok | 5.0 | [4.0, 6.0] | 3 |  |
        <BLANKLINE>
        1 of 1 jobs finished; 0 failed or left no result.
        <BLANKLINE>
    """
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
    atomic_write(path, "\n".join(lines) + "\n")


def public(row: dict[str, Any]) -> dict[str, Any]:
    """The row without its private keys (those starting with ``_``), as the files hold it.

    Examples:
        >>> public({"job": "0", "_config": None, "status": "ok"})
        {'job': '0', 'status': 'ok'}
    """
    return {k: v for k, v in row.items() if not k.startswith("_")}


def write_csv(rows: list[dict[str, Any]], first: list[str], path: Path) -> None:
    """Writes ``rows`` as CSV: the ``first`` columns, then every other key of any row, sorted.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "jobs.csv"
        >>> write_csv([{"job": "0", "b": 1, "a": 2}, {"job": "1", "c": 3}], ["job"], path)
        >>> path.read_text().splitlines()
        ['job,a,b,c', '0,2,1,', '1,,,3']
    """
    fields = first + sorted({k for r in rows for k in r} - set(first))
    with open(path, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)


def write_heatmaps(sweep: Sweep, out: Path) -> list[Path]:
    """One heatmap of the mean return over lambda x p_relax per value of the other setting keys.

    Each is ``heatmap_<key>=<value>_....png`` (``multicalf.nu`` and the other keys that vary between settings;
    ``heatmap_all.png`` when none is shown).

    Returns:
        the files written.

    Examples:
        >>> import tempfile
        >>> group = {"multicalf.decay": 0.9, "multicalf.p_relax": 0.8, "multicalf.nu": 0.01, "mean_return": 5.0,
        ...          "n": 1}
        >>> sweep = Sweep(jobs=[], groups=[group], columns=[*AXES, "multicalf.nu"], replicate_keys=[])
        >>> [p.name for p in write_heatmaps(sweep, Path(tempfile.mkdtemp()))]
        ['heatmap_nu=0.01.png']
    """
    import numpy as np
    from matplotlib.figure import Figure  # the object API: no backend is chosen for the caller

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
        fig = Figure(figsize=(1.2 * len(ps) + 2, 1.0 * len(decays) + 1.5))
        ax = fig.subplots()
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
        written.append(path)
    return written


def aggregate(root: Path, out: Path | None = None, *, replicate_keys: Sequence[str] = ()) -> Sweep:
    """Aggregates the jobs under ``root`` into ``out`` (default ``root``); returns what it found.

    Writes ``sweep.md`` (:func:`write_markdown`), ``sweep.csv`` (one row per setting), ``jobs.csv`` (one row per
    job), ``sweep.json`` and, for a sweep over pairs (``agents.base`` or ``agents.alt`` among the columns), the map
    over pairs (``torchrl_multicalf.evaluation.pair_map.write_pair_map``), else the heatmaps
    (:func:`write_heatmaps`). The figures and the map of an earlier pass are removed first, so running it twice
    gives the same files.

    Args:
        root (Path): the multirun folder.
        out (Path or None): the output folder. Defaults to ``root``.

    Keyword Args:
        replicate_keys (sequence of str): more keys whose values are replicates (:func:`is_replicate_key`).

    Raises:
        FileNotFoundError: ``root`` is not a folder.

    Examples:
        >>> import tempfile
        >>> root = Path(tempfile.mkdtemp())
        >>> (root / "0" / ".hydra").mkdir(parents=True)
        >>> _ = (root / "0" / ".hydra" / "overrides.yaml").write_text("- multicalf.decay=0.9\\n")
        >>> _ = (root / "0" / "error.txt").write_text("RuntimeError: the env crashed\\n")
        >>> sweep = aggregate(root)
        >>> [(j["status"], j["error"]) for j in sweep.problems]
        [('failed', 'RuntimeError: the env crashed')]
        >>> sorted(p.name for p in root.iterdir() if p.is_file())
        ['jobs.csv', 'sweep.csv', 'sweep.json', 'sweep.md']
    """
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
    atomic_write((out / "sweep.json"), json.dumps(summary, indent=2, sort_keys=True))
    for old in (*out.glob("pairs_*.png"), out / "pairs.md", out / "pairs.csv"):
        old.unlink(missing_ok=True)
    if any(k in sweep.columns for k in PAIR_KEYS[:2]):  # a sweep over pairs: the map instead of lambda x p_relax
        write_pair_map([public(j) for j in sweep.jobs if j["status"] == "ok"], out)
    else:
        write_heatmaps(sweep, out)
    return sweep


def problem_report(sweep: Sweep) -> str:
    """The error message naming the jobs that did not finish, one per line (``""`` when every job finished).

    Examples:
        >>> jobs = [{"job": "0", "num": 0, "overrides": "multicalf.decay=0.5", "status": "ok", "error": ""},
        ...         {"job": "", "num": 1, "overrides": "multicalf.decay=0.9", "status": "not started",
        ...          "error": "job of the sweep (multirun.yaml) without a folder"}]
        >>> print(problem_report(Sweep(jobs=jobs, groups=[], columns=[], replicate_keys=[])))
        error: 1 of 2 jobs failed or left no result:
          job #1 (multicalf.decay=0.9): not started: job of the sweep (multirun.yaml) without a folder
    """
    if not sweep.problems:
        return ""
    lines = [f"error: {len(sweep.problems)} of {len(sweep.jobs)} jobs failed or left no result:"]
    for j in sweep.problems:
        name = f"job {j['job']}" if j["job"] else f"job #{j['num']}"
        lines.append(f"  {name} ({j['overrides']}): {j['status']}: {j['error']}")
    if sweep.unlisted:
        lines.append(f"  jobs that never started cannot be listed: {sweep.unlisted}")
    return "\n".join(lines)
