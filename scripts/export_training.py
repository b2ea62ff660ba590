"""Copy a training run's CSV logs and learning curve into ``docs/results/training/<name>/``.

Run ``python scripts/export_training.py RUN_DIR NAME`` (``RUN_DIR`` is the Hydra run folder of
``train_td3.py`` or ``train_ppo.py``). The curve is redrawn from the CSVs, so it also covers runs
that were stopped or resumed into the same folder.
"""

from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from torchrl_multicalf.training import plot_learning_curve

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("run_dir", type=Path)
    parser.add_argument("name")
    parser.add_argument("--title", default=None)
    args = parser.parse_args()
    scalars = next(args.run_dir.glob("*/scalars"), None)
    if scalars is None:
        raise FileNotFoundError(f"no <exp_name>/scalars folder (TorchRL CSV logger) under {str(args.run_dir)!r}.")
    out = ROOT / "docs" / "results" / "training" / args.name
    if out.exists():
        shutil.rmtree(out)
    shutil.copytree(scalars, out / "scalars")
    plot_learning_curve(scalars, out / "learning_curve.png", title=args.title or args.name)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
