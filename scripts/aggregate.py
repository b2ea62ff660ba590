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
:func:`torchrl_multicalf.evaluation.pair_map.write_pair_map`. The aggregation itself is
:mod:`torchrl_multicalf.evaluation.aggregation`.

``--render-only``: the folder is an earlier aggregation's output; the map (``pairs.*``) is written again from its
``jobs.csv``, each cell judged by the current verdict rule
(:func:`torchrl_multicalf.evaluation.pair_map.rejudge`), nothing else is read or written. The minimum meaningful
difference is each cell's ``gain_margin``; a ``jobs.csv`` from before it takes ``--manifest CSV``, a checkpoint
manifest of the same episodes (the ladder's), whose better component's standard deviation gives the margin
(:func:`torchrl_multicalf.evaluation.pair_map.manifest_margin`). It prints each changed verdict.

    python scripts/aggregate.py docs/results/pairs --render-only --manifest checkpoints/hopper-v5/ladder/manifest.csv
"""

from __future__ import annotations

import argparse
import csv
import sys
from collections.abc import Sequence
from pathlib import Path

from torchrl_multicalf.evaluation.aggregation import aggregate, problem_report
from torchrl_multicalf.evaluation.pair_map import manifest_margin, read_pair_jobs, rejudge, write_pair_map


def render_only(folder: Path, manifest: Path | None) -> int:
    """Writes ``folder``'s map again from its ``jobs.csv`` under the current verdict rule; prints what changed."""
    jobs = read_pair_jobs(folder / "jobs.csv")
    rows = None
    if manifest is not None:
        with open(manifest, newline="") as f:
            rows = list(csv.DictReader(f))
    judged = []
    for job in jobs:
        if job.get("gain_margin") is not None:
            margin, error = float(job["gain_margin"]), 0.0
        elif rows is not None:
            margin, error = manifest_margin(job, rows)
        else:
            print(f"error: job {job['job']} has no gain_margin: give --manifest", file=sys.stderr)
            return 2
        judged.append(rejudge(job, margin, margin_error=error))
    for old in folder.glob("pairs_*.png"):
        old.unlink()
    write_pair_map(judged, folder)
    for j in judged:
        if j["verdict"] != j["old_verdict"]:
            print(
                f"job {j['job']} ({j['overrides']}): {j['old_verdict']} -> {j['verdict']}: {j['gain']:+.1f} "
                f"[{j['gain_ci_low']:+.1f}, {j['gain_ci_high']:+.1f}], p = {j['gain_p']:.4f}, "
                f"margin {j['gain_margin']:.2f}"
            )
    print((folder / "pairs.md").read_text())
    return 0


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
    parser.add_argument(
        "--render-only",
        action="store_true",
        help="write the map over pairs again from the folder's jobs.csv under the current verdict rule",
    )
    parser.add_argument(
        "--manifest",
        type=Path,
        default=None,
        help="with --render-only: a checkpoint manifest of the same episodes, for cells saved without gain_margin",
    )
    args = parser.parse_args(argv)
    if args.render_only:
        return render_only(args.multirun_dir, args.manifest)
    sweep = aggregate(args.multirun_dir, args.out, replicate_keys=args.replicate_keys)
    print((args.out or args.multirun_dir).joinpath("sweep.md").read_text())
    if sweep.problems:
        print(problem_report(sweep), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
