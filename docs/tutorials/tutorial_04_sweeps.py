"""
Sweeping lambda, p_relax and nu with Hydra multirun
===================================================

``scripts/evaluate.py`` is a Hydra app: ``-m`` sweeps any ``multicalf.*`` key. The configs in
``conf/sweep/`` choose the grid and evaluate Multi-CALF only; ``scripts/aggregate.py`` turns the
multirun folder into one table and heatmaps. This page runs a 2 x 2 grid on the mock env (so it
needs no MuJoCo) with the local joblib launcher; on Hopper drop ``env.name=mock``. For a cluster,
add ``hydra/launcher=slurm`` (submitit) or ``hydra/launcher=ray_cluster`` (see :doc:`../sweeps`).
"""

# sphinx_gallery_thumbnail_path = "results/sweep/heatmap_nu=0.01.png"

import subprocess
import sys
import tempfile
from pathlib import Path

root = Path.cwd()
while not (root / "scripts" / "evaluate.py").is_file():  # the build runs from docs/
    root = root.parent
sweep_dir = Path(tempfile.mkdtemp()) / "sweep"
cmd = [
    sys.executable,
    str(root / "scripts" / "evaluate.py"),
    "-m",
    "+sweep=lambda_p_relax",
    "env.name=mock",
    "env.max_episode_steps=20",
    "env.num_envs=4",
    "output.figures=false",
    "multicalf.decay=0.5,0.9",
    "multicalf.p_relax=0.2,1.0",
    f"hydra.sweep.dir={sweep_dir}",
]
print(" ".join(cmd[1:]))
_ = subprocess.run(cmd, check=True, capture_output=True, cwd=root)

# %%
# Collect the four jobs. Failed or missing jobs would be listed with their error, not dropped.
out = subprocess.run(
    [sys.executable, str(root / "scripts" / "aggregate.py"), str(sweep_dir)],
    check=True,
    capture_output=True,
    text=True,
    cwd=root,
)
print(out.stdout)
