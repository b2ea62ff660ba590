"""Evaluate Multi-CALF on every paper-like pair of the checkpoint ladder (pre-registered: docs/results/when_it_pays.md).

A *paper-like pair* is a TD3 ladder file (base) and a PPO ladder file (alternative) whose manifest means are within
5% of each other with PPO ahead: ``m_td3 < m_ppo`` and ``m_ppo - m_td3 <= 0.05 * m_ppo`` (the paper's pair: 1632 and
1684). Each pair runs through ``scripts/evaluate.py`` at the paper's setting on 100 episodes whose initial states
were not used to select the pairs (env seed 1), with the TD3 and PPO episodes alone cached and reused across pairs.
Then ``summary.md`` / ``summary.csv`` list every pair beside the paper's Table 1. The rule, the settings and the
summary are :mod:`studies.ladder.paper_like_pairs`.

Run from the repository root:

    python -m studies.ladder.run_pairs --out docs/results/paper_like

``--list`` only prints the pairs. Pairs whose folder already has a ``results.json`` are not run again (a re-run
after the ladder grows adds the new pairs); ``--rerun`` runs every pair. ``--render-only`` runs none: it writes each
pair's tables again from its ``results.json`` (the verdicts by the current rule,
:func:`torchrl_multicalf.evaluation.report.rewrite_tables`), then the summary, and prints each changed verdict.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

from studies.ladder.paper_like_pairs import (
    SETTINGS,
    pair_name,
    paper_like_pairs,
    read_manifest,
    write_summary,
)
from torchrl_multicalf.evaluation.report import rewrite_tables

REPO_ROOT = Path(__file__).resolve().parents[2]
LADDER = REPO_ROOT / "checkpoints" / "hopper-v5" / "ladder"


def run_pair(t: dict, p: dict, out: Path, cache: Path) -> None:
    cmd = [
        sys.executable,
        str(REPO_ROOT / "scripts" / "evaluate.py"),
        f"agents.base={LADDER / t['file']}",
        f"agents.alt={LADDER / p['file']}",
        *SETTINGS,
        f"cache.dir={cache}",
        f"hydra.run.dir={out}",
    ]
    subprocess.run(cmd, check=True, cwd=REPO_ROOT, env={**os.environ, "RL_WARNINGS": "0"})


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--manifest", type=Path, default=LADDER / "manifest.csv")
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "outputs" / "paper_like")
    parser.add_argument("--cache", type=Path, default=REPO_ROOT / "outputs" / "paper_like" / "cache")
    parser.add_argument("--list", action="store_true", help="only print the pairs")
    parser.add_argument("--rerun", action="store_true", help="run pairs that already have results again")
    parser.add_argument(
        "--render-only", action="store_true", help="run no pair: write the tables again from each results.json"
    )
    args = parser.parse_args(argv)
    pairs = paper_like_pairs(read_manifest(args.manifest))
    for t, p in pairs:
        print(f"{t['file']} ({t['eval_return_mean']:.1f})  {p['file']} ({p['eval_return_mean']:.1f})")
    print(f"{len(pairs)} paper-like pairs")
    if args.list or not pairs:
        return 0
    args.out.mkdir(parents=True, exist_ok=True)
    for t, p in pairs:
        folder = args.out / pair_name(t, p)
        if args.render_only:
            if not (folder / "results.json").is_file():
                print(
                    f"{folder} has no results.json: nothing to render (run it without --render-only)", file=sys.stderr
                )
                return 1
            for against, old, new in rewrite_tables(folder)[1]:
                if old != new:
                    print(f"{pair_name(t, p)}: Multi-CALF - {against}: {old} -> {new}")
        elif args.rerun or not (folder / "results.json").is_file():
            run_pair(t, p, folder, args.cache)
    print(write_summary(pairs, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
