"""The core imports and works with its own dependencies only (torch, torchrl, tensordict, numpy).

Run by ``.ci/run`` in a second fresh venv that installs the package as a wheel (``pip install .``, no extra), from
another folder: it first checks that none of the experiment kit's dependencies is installed there and that the package
imported is the installed one (no file of the repository reached by path), then combines two policies with the module
and with the transform on the mock env and checks that both take the same decisions, and loads a shipped checkpoint
through ``$TORCHRL_MULTICALF_CHECKPOINTS``.
"""

from __future__ import annotations

import importlib.util
import os
import sys
from pathlib import Path

import torch
from torchrl.envs import Compose, InitTracker, TransformedEnv

KIT = ("gymnasium", "mujoco", "hydra", "omegaconf", "scipy", "matplotlib", "stable_baselines3")
present = [name for name in KIT if importlib.util.find_spec(name) is not None]
if present:
    sys.exit(f"check_core: this venv should hold the core dependencies only, and has {present}")

import torchrl_multicalf  # noqa: E402

repo = Path(__file__).resolve().parents[1]
if Path(torchrl_multicalf.__file__).resolve().is_relative_to(repo):
    sys.exit(
        f"check_core: torchrl_multicalf was imported from the repository ({torchrl_multicalf.__file__}), not the wheel"
    )
from torchrl_multicalf import GeometricRelax, MultiCALFModule, MultiCALFTransform, compile_policy  # noqa: E402
from torchrl_multicalf.agents import load_td3  # noqa: E402  (the loaders are core)
from torchrl_multicalf.controllers import LQRController  # noqa: E402, F401
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv  # noqa: E402

policy = MultiCALFModule(
    ConstantActor([1.0]),
    LinearValue([1.0, 0.0], bias=-1.5),
    ConstantActor([-1.0]),
    LinearValue([0.0, 0.0]),
    relax=GeometricRelax(0.9, 0.9),
    nu=0.1,
    seed=0,
)
env = TransformedEnv(MockEnv([5, 9, 7]), Compose(InitTracker(), policy.make_tensordict_primer()))
module_run = env.rollout(16, policy, break_when_any_done=False)
transform = MultiCALFTransform(policy.alt_actor, policy.base_value, policy.alt_value, options=policy.rule.options)
transform_run = TransformedEnv(MockEnv([5, 9, 7]), Compose(InitTracker(), transform)).rollout(
    16, policy.base_actor, break_when_any_done=False
)
use = module_run["multicalf", "use_base"]
assert use.any() and not use.all(), use
assert torch.equal(transform_run["next", "multicalf", "use_base"], use)
compiled = compile_policy(policy)
compiled_run = env.rollout(16, compiled, break_when_any_done=False)
assert torch.equal(compiled_run["multicalf", "use_base"], use)
from torchrl_multicalf.agents.checkpoint import CheckpointError, shipped_checkpoint  # noqa: E402

try:  # a wheel has no checkpoints/ beside it: one clear error, then the folder named by the environment
    shipped_checkpoint("hopper-v5/td3.pt")
    sys.exit("check_core: a wheel install found shipped checkpoints without TORCHRL_MULTICALF_CHECKPOINTS")
except CheckpointError as error:
    assert "TORCHRL_MULTICALF_CHECKPOINTS" in str(error), error
os.environ["TORCHRL_MULTICALF_CHECKPOINTS"] = str(repo / "checkpoints")
actor, _ = load_td3(shipped_checkpoint("hopper-v5/td3.pt"))
loaded = sorted({m.split(".")[0] for m in sys.modules} & set(KIT))
assert not loaded, loaded
print(f"check_core: torchrl_multicalf {torchrl_multicalf.__version__} works with its core dependencies only")
