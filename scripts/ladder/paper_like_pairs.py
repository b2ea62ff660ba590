"""Evaluate Multi-CALF on every paper-like pair of the checkpoint ladder (pre-registered: docs/results/when_it_pays.md).

A *paper-like pair* is a TD3 ladder file (base) and a PPO ladder file (alternative) whose manifest means are within
5% of each other with PPO ahead: ``m_td3 < m_ppo`` and ``m_ppo - m_td3 <= 0.05 * m_ppo`` (the paper's pair: 1632 and
1684). Each pair runs through ``scripts/evaluate.py`` at the paper's setting on 100 episodes whose initial states
were not used to select the pairs (env seed 1), with the TD3 and PPO episodes alone cached and reused across pairs.
Then ``summary.md`` / ``summary.csv`` list every pair beside the paper's Table 1.

Run from the repository root:

    python scripts/ladder/paper_like_pairs.py --out docs/results/paper_like

``--list`` only prints the pairs. Pairs whose folder already has a ``results.json`` are not run again (a re-run
after the ladder grows adds the new pairs); ``--rerun`` runs every pair.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

from torchrl_multicalf.experiments.pair_map import verdict_counts
from torchrl_multicalf.experiments.stats import format_p

REPO_ROOT = Path(__file__).resolve().parents[2]
LADDER = REPO_ROOT / "checkpoints" / "hopper-v5" / "ladder"
#: The pre-registered evaluation (docs/results/when_it_pays.md): do not change after seeing results.
SETTINGS = (
    "env.num_envs=100",
    "env.seed=1",
    "multicalf.p_relax=0.8",
    "multicalf.decay=0.99",
    "multicalf.nu=0.01",
    "multicalf.improvement=relative",
    "multicalf.monotone_guard=false",
    "multicalf.seed=0",
    "agents.base_reduce=min",
    "output.figures=false",
)
TOLERANCE = 0.05
#: The paper's Table 1 (Hopper-v5, 1000 steps): mean +/- std.
PAPER = {"TD3": (1632.0, 6.2), "PPO": (1684.0, 7.1), "Multi-CALF": (1719.0, 54.0)}


def read_manifest(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return [{**r, "eval_return_mean": float(r["eval_return_mean"])} for r in csv.DictReader(f)]


def paper_like_pairs(manifest: list[dict], tolerance: float = TOLERANCE) -> list[tuple[dict, dict]]:
    """Every (TD3, PPO) pair of the manifest within ``tolerance`` of the PPO mean, PPO ahead, by TD3 then PPO file."""
    td3 = [r for r in manifest if r["algo"] == "td3"]
    ppo = [r for r in manifest if r["algo"] == "ppo"]
    pairs = []
    for t in td3:
        for p in ppo:
            mt, mp = t["eval_return_mean"], p["eval_return_mean"]
            if mt < mp and mp - mt <= tolerance * mp:
                pairs.append((t, p))
    return sorted(pairs, key=lambda tp: (tp[0]["file"], tp[1]["file"]))


def pair_name(t: dict, p: dict) -> str:
    return f"{Path(t['file']).stem}__{Path(p['file']).stem}"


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


def summarize(pairs: list[tuple[dict, dict]], out: Path) -> str:
    rows = []
    for t, p in pairs:
        data = json.loads((out / pair_name(t, p) / "results.json").read_text())
        by = {r["policy"]: r for r in data["rows"]}
        comps = {c["against"]: c for c in data["comparisons"]}
        best = data["comparison"]
        rows.append(
            {
                "td3": t["file"],
                "ppo": p["file"],
                "selection_td3": t["eval_return_mean"],
                "selection_ppo": p["eval_return_mean"],
                **{
                    f"{k}_{s}": by[k][f]
                    for k in ("TD3", "PPO", "Multi-CALF")
                    for s, f in (
                        ("mean", "mean_return"),
                        ("std", "std_return"),
                        ("ci_low", "ci_low"),
                        ("ci_high", "ci_high"),
                        ("falls", "fall_rate"),
                    )
                },
                "better": best["against"],
                "gain": best["mean_difference"],
                "gain_ci_low": best["ci_low"],
                "gain_ci_high": best["ci_high"],
                "gain_p": best["p_value"],
                "verdict": best["verdict"],
                "vs_td3": comps["TD3"]["mean_difference"],
                "vs_ppo": comps["PPO"]["mean_difference"],
                "base_count_mean": data["base_count_mean"],
                "relax_total": data["relax_total"],
                "episodes": by["Multi-CALF"]["episodes"],
            }
        )
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["td3", "ppo"])
        writer.writeheader()
        writer.writerows(rows)

    def cell(r: dict, k: str) -> str:
        return f"{r[f'{k}_mean']:.0f} +/- {r[f'{k}_std']:.0f} ({r[f'{k}_falls']:.0%} fall)"

    lines = [
        "| pair (TD3 base, PPO alternative) | selected at (TD3, PPO) | TD3 | PPO | Multi-CALF | better | "
        "Multi-CALF - better [95% CI] | p | verdict | base actions / budget |",
        "|" + "---|" * 10,
        f"| paper, Table 1 | - | {PAPER['TD3'][0]:.0f} +/- {PAPER['TD3'][1]} | {PAPER['PPO'][0]:.0f} +/- "
        f"{PAPER['PPO'][1]} | {PAPER['Multi-CALF'][0]:.0f} +/- {PAPER['Multi-CALF'][1]:.0f} | PPO | "
        f"{PAPER['Multi-CALF'][0] - PAPER['PPO'][0]:+.0f} (no CI given) | - | - | - |",
    ]
    for r in rows:
        lines.append(
            f"| {Path(r['td3']).stem}, {Path(r['ppo']).stem} | {r['selection_td3']:.0f}, {r['selection_ppo']:.0f} | "
            f"{cell(r, 'TD3')} | {cell(r, 'PPO')} | {cell(r, 'Multi-CALF')} | {r['better']} | "
            f"{r['gain']:+.1f} [{r['gain_ci_low']:+.1f}, {r['gain_ci_high']:+.1f}] | {format_p(r['gain_p'])} | "
            f"{r['verdict']} | {r['base_count_mean']:.1f} / {r['relax_total']:.0f} |"
        )
    counts = verdict_counts(rows)
    lines += [
        "",
        f"{len(rows)} paper-like pairs, {rows[0]['episodes'] if rows else 0} episodes each (env seed 1): Multi-CALF "
        f"pays against the better component in {counts['pays']}, costs in {counts['costs']}, inconclusive in "
        f"{counts['inconclusive']}.",
    ]
    md = "\n".join(lines) + "\n"
    (out / "summary.md").write_text(md)
    return md


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--manifest", type=Path, default=LADDER / "manifest.csv")
    parser.add_argument("--out", type=Path, default=REPO_ROOT / "outputs" / "paper_like")
    parser.add_argument("--cache", type=Path, default=REPO_ROOT / "outputs" / "paper_like" / "cache")
    parser.add_argument("--list", action="store_true", help="only print the pairs")
    parser.add_argument("--rerun", action="store_true", help="run pairs that already have results again")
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
        if args.rerun or not (folder / "results.json").is_file():
            run_pair(t, p, folder, args.cache)
    print(summarize(pairs, args.out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
