"""The paper-like pairs of the checkpoint ladder (pre-registered: ``docs/results/when_it_pays.md``).

A *paper-like pair* is a TD3 ladder file (base) and a PPO ladder file (alternative) whose manifest means are within
:data:`TOLERANCE` of each other with PPO ahead (:func:`paper_like_pairs`; the paper's pair: 1632 and 1684). Each pair
is evaluated by ``scripts/evaluate.py`` with the registered :data:`SETTINGS`, and :func:`write_summary` lists every
pair beside the paper's Table 1 (:data:`PAPER`). ``studies/ladder/run_pairs.py`` runs the study.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.evaluation.pair_map import verdict_counts
from torchrl_multicalf.evaluation.stats import format_p

__all__ = [
    "PAPER",
    "SETTINGS",
    "TOLERANCE",
    "pair_name",
    "paper_like_pairs",
    "read_manifest",
    "summary_markdown",
    "summary_row",
    "write_summary",
]

#: The pre-registered evaluation (``docs/results/when_it_pays.md``), not to be changed after seeing results.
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
#: How far behind the PPO mean a TD3 mean may be, as a fraction of the PPO mean.
TOLERANCE = 0.05
#: The paper's Table 1 (Hopper-v5, 1000 steps), mean and std per policy.
PAPER = {"TD3": (1632.0, 6.2), "PPO": (1684.0, 7.1), "Multi-CALF": (1719.0, 54.0)}

#: The per-policy columns of ``summary.csv``, each a suffix and the ``results.json`` row field it comes from.
_POLICY_FIELDS = (
    ("mean", "mean_return"),
    ("std", "std_return"),
    ("ci_low", "ci_low"),
    ("ci_high", "ci_high"),
    ("falls", "fall_rate"),
)


def read_manifest(path: str | os.PathLike) -> list[dict[str, Any]]:
    """The rows of a ladder's ``manifest.csv``, with ``eval_return_mean`` as a float (the other fields as read).

    Args:
        path (path-like): the manifest file.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "manifest.csv"
        >>> _ = path.write_text("file,algo,eval_return_mean\\ntd3_a.pt,td3,950.5\\n")
        >>> read_manifest(path)
        [{'file': 'td3_a.pt', 'algo': 'td3', 'eval_return_mean': 950.5}]
    """
    with open(path, newline="") as f:
        return [{**r, "eval_return_mean": float(r["eval_return_mean"])} for r in csv.DictReader(f)]


def paper_like_pairs(
    manifest: Sequence[dict[str, Any]], tolerance: float = TOLERANCE
) -> list[tuple[dict[str, Any], dict[str, Any]]]:
    """Every (TD3, PPO) pair of the manifest within ``tolerance`` of the PPO mean, PPO ahead, by TD3 then PPO file.

    ``m_td3 < m_ppo`` and ``m_ppo - m_td3 <= tolerance * m_ppo``.

    Args:
        manifest (sequence of dict): rows with ``file``, ``algo`` (``"td3"`` / ``"ppo"``) and ``eval_return_mean``.
        tolerance (float): the largest gap, as a fraction of the PPO mean. Defaults to :data:`TOLERANCE`.

    Examples:
        >>> rows = [{"file": f, "algo": f[:3], "eval_return_mean": m}
        ...         for f, m in (("td3_a.pt", 950.0), ("td3_b.pt", 1010.0), ("ppo_x.pt", 1000.0))]
        >>> [(t["file"], p["file"]) for t, p in paper_like_pairs(rows)]
        [('td3_a.pt', 'ppo_x.pt')]
    """
    td3 = [r for r in manifest if r["algo"] == "td3"]
    ppo = [r for r in manifest if r["algo"] == "ppo"]
    pairs = []
    for t in td3:
        for p in ppo:
            mt, mp = t["eval_return_mean"], p["eval_return_mean"]
            if mt < mp and mp - mt <= tolerance * mp:
                pairs.append((t, p))
    return sorted(pairs, key=lambda tp: (tp[0]["file"], tp[1]["file"]))


def pair_name(t: dict[str, Any], p: dict[str, Any]) -> str:
    """The folder name of a pair's evaluation: the two file stems.

    Examples:
        >>> pair_name({"file": "td3_s1_00425000.pt"}, {"file": "ppo_s2_00401408.pt"})
        'td3_s1_00425000__ppo_s2_00401408'
    """
    return f"{Path(t['file']).stem}__{Path(p['file']).stem}"


def summary_row(t: dict[str, Any], p: dict[str, Any], data: dict[str, Any]) -> dict[str, Any]:
    """One row of ``summary.csv``: a pair's manifest means and its ``scripts/evaluate.py`` results.

    Args:
        t (dict): the TD3 manifest row.
        p (dict): the PPO manifest row.
        data (dict): the pair's ``results.json`` (rows ``TD3``, ``PPO`` and ``Multi-CALF``, and a comparison
            against each component, the better one first).

    Examples:
        >>> row = {"mean_return": 10.0, "std_return": 1.0, "ci_low": 9.0, "ci_high": 11.0, "fall_rate": 0.5}
        >>> c = {"mean_difference": -2.0, "ci_low": -3.0, "ci_high": -1.0, "p_value": 0.01, "verdict": "costs"}
        >>> data = {"rows": [{**row, "policy": k, "episodes": 4} for k in ("TD3", "PPO", "Multi-CALF")],
        ...         "comparisons": [{**c, "against": "PPO"}, {**c, "against": "TD3"}],
        ...         "base_count_mean": 3.0, "relax_total": 80.0}
        >>> data["comparison"] = data["comparisons"][0]
        >>> r = summary_row({"file": "td3_a.pt", "eval_return_mean": 9.5}, {"file": "ppo_b.pt",
        ...                  "eval_return_mean": 10.0}, data)
        >>> r["selection_td3"], r["PPO_falls"], r["better"], r["gain"], r["verdict"], r["episodes"]
        (9.5, 0.5, 'PPO', -2.0, 'costs', 4)
    """
    by = {r["policy"]: r for r in data["rows"]}
    comps = {c["against"]: c for c in data["comparisons"]}
    best = data["comparison"]
    return {
        "td3": t["file"],
        "ppo": p["file"],
        "selection_td3": t["eval_return_mean"],
        "selection_ppo": p["eval_return_mean"],
        **{f"{k}_{s}": by[k][f] for k in ("TD3", "PPO", "Multi-CALF") for s, f in _POLICY_FIELDS},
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


def _cell(r: dict[str, Any], k: str) -> str:
    return f"{r[f'{k}_mean']:.0f} +/- {r[f'{k}_std']:.0f} ({r[f'{k}_falls']:.0%} fall)"


def summary_markdown(rows: Sequence[dict[str, Any]]) -> str:
    """``summary.md``: the paper's Table 1, then one line per pair (:func:`summary_row`), then the verdict counts.

    Examples:
        >>> print(summary_markdown([]).splitlines()[-1])
        0 paper-like pairs, 0 episodes each (env seed 1): Multi-CALF pays against the better component in 0, costs \
in 0, inconclusive in 0.
    """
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
            f"{_cell(r, 'TD3')} | {_cell(r, 'PPO')} | {_cell(r, 'Multi-CALF')} | {r['better']} | "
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
    return "\n".join(lines) + "\n"


def write_summary(pairs: Sequence[tuple[dict[str, Any], dict[str, Any]]], out: str | os.PathLike) -> str:
    """Writes ``summary.csv`` and ``summary.md`` from each pair's ``out/<pair_name>/results.json``; returns the latter.

    Args:
        pairs (sequence): ``(TD3 row, PPO row)`` manifest pairs (:func:`paper_like_pairs`).
        out (path-like): the study's folder.

    Examples:
        >>> import tempfile
        >>> out = Path(tempfile.mkdtemp())
        >>> md = write_summary([], out)
        >>> (out / "summary.csv").read_text().splitlines(), md.count("\\n")
        (['td3,ppo'], 5)
    """
    out = Path(out)
    rows = [summary_row(t, p, json.loads((out / pair_name(t, p) / "results.json").read_text())) for t, p in pairs]
    with open(out / "summary.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]) if rows else ["td3", "ppo"])
        writer.writeheader()
        writer.writerows(rows)
    md = summary_markdown(rows)
    atomic_write((out / "summary.md"), md)
    return md
