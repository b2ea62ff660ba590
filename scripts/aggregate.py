"""Collect a Hydra multirun folder of ``scripts/evaluate.py`` jobs into one table and heatmaps.

Run ``python scripts/aggregate.py multirun/evaluate/<date>`` (or ``--out DIR``). Every job folder is
listed: finished jobs with their Multi-CALF return, failed or missing ones with their status and
error, never silently dropped. The outputs (``sweep.md``, ``sweep.csv``, ``sweep.json``,
``heatmap_nu=<nu>.png``) are rewritten from scratch, so running it twice gives the same files.
"""

from __future__ import annotations

import argparse
import csv
import json
from pathlib import Path

import yaml

PARAMS = ("multicalf.decay", "multicalf.p_relax", "multicalf.nu", "multicalf.improvement")


def read_job(job: Path) -> dict:
    overrides_file = job / ".hydra" / "overrides.yaml"
    overrides = yaml.safe_load(overrides_file.read_text()) if overrides_file.is_file() else []
    params = dict(o.lstrip("+").split("=", 1) for o in overrides if "=" in o)
    row: dict = {"job": job.name, **{k: params.get(k, "") for k in PARAMS}}
    results = job / "results.json"
    error = job / "error.txt"
    if results.is_file():
        data = json.loads(results.read_text())
        mc = next(r for r in data["rows"] if r["policy"] == "Multi-CALF")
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
    else:
        row.update(
            status="failed" if error.is_file() else "missing",
            error=error.read_text().strip() if error.is_file() else "no results.json",
        )
    return row


def job_dirs(root: Path) -> list[Path]:
    jobs = [p for p in root.iterdir() if p.is_dir() and (p / ".hydra").is_dir()]
    return sorted(jobs, key=lambda p: (not p.name.isdigit(), int(p.name) if p.name.isdigit() else 0, p.name))


def write_markdown(rows: list[dict], path: Path) -> None:
    cols = ["job", *PARAMS, "status", "mean_return", "ci_low", "ci_high", "base_count_mean", "relax_total", "error"]
    fmt = lambda v: f"{v:.1f}" if isinstance(v, float) else str(v)  # noqa: E731
    lines = ["| " + " | ".join(c.replace("multicalf.", "") for c in cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(fmt(r.get(c, "")) for c in cols) + " |" for r in rows]
    failed = [r for r in rows if r["status"] != "ok"]
    lines += ["", f"{len(rows) - len(failed)} of {len(rows)} jobs finished; {len(failed)} failed or missing."]
    path.write_text("\n".join(lines) + "\n")


def write_heatmaps(rows: list[dict], out: Path) -> list[Path]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [r for r in rows if r["status"] == "ok" and r["multicalf.decay"] and r["multicalf.p_relax"]]
    written = []
    for nu in sorted({r["multicalf.nu"] for r in ok}):
        sub = [r for r in ok if r["multicalf.nu"] == nu]
        decays = sorted({float(r["multicalf.decay"]) for r in sub})
        ps = sorted({float(r["multicalf.p_relax"]) for r in sub})
        grid = np.full((len(decays), len(ps)), np.nan)
        for r in sub:
            grid[decays.index(float(r["multicalf.decay"])), ps.index(float(r["multicalf.p_relax"]))] = r["mean_return"]
        fig, ax = plt.subplots(figsize=(1.2 * len(ps) + 2, 1.0 * len(decays) + 1.5))
        im = ax.imshow(grid, cmap="viridis", aspect="auto")
        for i in range(len(decays)):
            for j in range(len(ps)):
                ax.text(
                    j,
                    i,
                    "failed" if np.isnan(grid[i, j]) else f"{grid[i, j]:.0f}",
                    ha="center",
                    va="center",
                    color="w",
                    fontsize=8,
                )
        ax.set_xticks(range(len(ps)), [str(p) for p in ps])
        ax.set_yticks(range(len(decays)), [str(d) for d in decays])
        ax.set_xlabel("p_relax")
        ax.set_ylabel("lambda (decay)")
        ax.set_title(f"Multi-CALF mean return, nu={nu or 'default'}")
        fig.colorbar(im, ax=ax)
        fig.tight_layout()
        path = out / f"heatmap_nu={nu or 'default'}.png"
        fig.savefig(path, dpi=120)
        plt.close(fig)
        written.append(path)
    return written


def aggregate(root: Path, out: Path | None = None) -> list[dict]:
    """Aggregates the jobs under ``root``; returns one row per job folder."""
    if not root.is_dir():
        raise FileNotFoundError(f"multirun folder {str(root)!r} does not exist.")
    out = out or root
    out.mkdir(parents=True, exist_ok=True)
    rows = [read_job(job) for job in job_dirs(root)]
    if not rows:
        raise ValueError(f"no Hydra job folders (with .hydra/) under {str(root)!r}.")
    for old in out.glob("heatmap_nu=*.png"):
        old.unlink()
    write_markdown(rows, out / "sweep.md")
    with open(out / "sweep.csv", "w", newline="") as f:
        fields = sorted({k for r in rows for k in r}, key=lambda k: (k not in ("job", *PARAMS), k))
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        writer.writerows(rows)
    (out / "sweep.json").write_text(json.dumps(rows, indent=2, sort_keys=True))
    write_heatmaps(rows, out)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("multirun_dir", type=Path)
    parser.add_argument("--out", type=Path, default=None, help="output folder (default: the multirun folder)")
    args = parser.parse_args()
    rows = aggregate(args.multirun_dir, args.out)
    print((args.out or args.multirun_dir).joinpath("sweep.md").read_text())
    if any(r["status"] != "ok" for r in rows):
        print("warning: some jobs failed or are missing (listed above).")


if __name__ == "__main__":
    main()
