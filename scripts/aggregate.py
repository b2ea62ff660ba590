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
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from torchrl_multicalf.evaluation.aggregation import aggregate, problem_report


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
        print(problem_report(sweep), file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
