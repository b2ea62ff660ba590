"""
Reproduce the Hopper table with the shipped checkpoints
=======================================================

``checkpoints/hopper-v5/`` holds a TD3 (base) and a PPO (alternative) agent trained with this
package's scripts. ``scripts/evaluate.py`` evaluates TD3 alone, PPO alone and Multi-CALF on the
same initial states and writes the paper's Table 1 with bootstrap intervals and a paired test.
The full run (10 episodes of 1000 steps per policy) is the README's main job; this page runs a
reduced version (3 episodes, 200 steps) so the documentation builds quickly: its recommendation says there are
too few episodes for a verdict (an exact sign-flip test needs 6 pairs to reach p < 0.05, whatever the bootstrap
interval says) and how many would resolve the observed spread. The full result is in ``docs/results/hopper.md``.
"""

# sphinx_gallery_thumbnail_path = "results/hopper/returns.png"

import json
import subprocess
import sys
import tempfile
from pathlib import Path

import torch
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents import load_ppo, load_td3, shipped_checkpoint
from torchrl_multicalf.envs import make_gym_env

root = Path.cwd()
while not (root / "scripts" / "evaluate.py").is_file():  # the build runs from docs/
    root = root.parent
out = Path(tempfile.mkdtemp())
_ = subprocess.run(
    [
        sys.executable,
        str(root / "scripts" / "evaluate.py"),
        "env.num_envs=3",
        "env.max_episode_steps=200",
        f"hydra.run.dir={out}",
    ],
    check=True,
    capture_output=True,
    cwd=root,
)
print((out / "results.md").read_text())

# %%
# The same objects in Python: load the agents, build the module, and look at where the base acted.
# ``shipped_checkpoint`` finds the shipped files from any working directory, and ``env=`` checks that the
# checkpoint's observation and action sizes are the env's (a Hopper checkpoint in a Walker2d env is refused
# with both named, instead of failing inside the first matrix product).
#
# ``make_gym_env(num_envs=2)`` is a batched env: its rollout is ``[2, T]``, indexed ``rollout[i, t]``.
# ``make_gym_env(num_envs=1)`` returns an *unbatched* env (no leading env dimension): its rollout is ``[T]``,
# indexed ``rollout[t]`` (``rollout[:, t]`` raises: there is no second batch dimension).
env = make_gym_env("Hopper-v5", num_envs=2, max_episode_steps=200, seed=0)
base = load_td3(shipped_checkpoint("hopper-v5/td3.pt"), env=env)
alt = load_ppo(shipped_checkpoint("hopper-v5/ppo.pt"), env=env)
policy = MultiCALFModule(
    *base, *alt, relax=GeometricRelax(0.8, 0.99), nu=0.01, generator=torch.Generator().manual_seed(0)
)
env = make_gym_env(
    "Hopper-v5", num_envs=2, max_episode_steps=200, seed=0, extra_transforms=[policy.make_tensordict_primer()]
)
with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
    rollout = env.rollout(200, policy, break_when_any_done=False)
steps = torch.nonzero(rollout["multicalf", "use_base"][0].flatten()).flatten().tolist()
print("env 0: the base (TD3) acted at steps", steps)
print(json.dumps({"base_count": rollout["next", "multicalf", "base_count"][:, -1].flatten().tolist()}))
