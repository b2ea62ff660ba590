"""Copy a training run's CSV logs and learning curve into ``docs/results/training/<name>/``.

Run ``python scripts/export_training.py RUN_DIR NAME`` (``RUN_DIR`` is the Hydra run folder of
``train_td3.py`` or ``train_ppo.py``). The curve is redrawn from the CSVs, so it also covers runs
that were stopped or resumed into the same folder. A run resumed into another folder
(``checkpoint.resume=...``) is appended with ``--resumed RUN_DIR2`` (repeatable, in order): each
metric's rows are concatenated, and rows at or before the previous part's last frame are dropped.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.training.helpers import plot_learning_curve

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("name")
    parser.add_argument("--title", default=None)
    parser.add_argument("--resumed", type=Path, action="append", default=[], help="a later part of the same run")
    parser.add_argument("--out", type=Path, default=None, help="default: docs/results/training/NAME")
    args = parser.parse_args()
    parts = [_scalars(run) for run in [args.run_dir, *args.resumed]]
    out = args.out or ROOT / "docs" / "results" / "training" / args.name
    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(parts[0], out / "scalars")
    for part in parts[1:]:
        for csv in sorted(part.rglob("*.csv")):
            _append(out / "scalars" / csv.relative_to(part), csv)
    plot_learning_curve(out / "scalars", out / "learning_curve.png", title=args.title or args.name)
    print(f"wrote {out}")


def _scalars(run_dir: Path) -> Path:
    scalars = next(run_dir.glob("*/scalars"), None)
    if scalars is None:
        raise FileNotFoundError(f"no <exp_name>/scalars folder (TorchRL CSV logger) under {str(run_dir)!r}.")
    return scalars


def _append(target: Path, csv: Path) -> None:
    """Appends ``csv``'s rows (``frame,value``) to ``target``, keeping only frames after its last one."""
    old = target.read_text().splitlines() if target.exists() else []
    last = float(old[-1].split(",")[0]) if old else float("-inf")
    new = [row for row in csv.read_text().splitlines() if row and float(row.split(",")[0]) > last]
    target.parent.mkdir(parents=True, exist_ok=True)
    atomic_write(target, "\n".join([*old, *new]) + "\n")


if __name__ == "__main__":
    main()
