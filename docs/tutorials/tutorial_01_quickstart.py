"""
Quickstart: two policies, one collector
=======================================

Combine a base and an alternative actor-critic with :class:`~torchrl_multicalf.MultiCALFModule` and
collect with TorchRL's :class:`~torchrl.collectors.Collector` over a batched env. The mock env and
critics of ``torchrl_multicalf.testing`` stand in for trained agents (see the Hopper tutorial
for real ones): the base pushes with ``+1`` and its critic grows with the step index; the
alternative pushes with ``-1`` and its critic is flat.
"""

# sphinx_gallery_thumbnail_path = "results/hopper/base_fraction.png"

import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

policy = MultiCALFModule(
    ConstantActor([1.0]),
    LinearValue([1.0, 0.0], bias=1.0),  # base actor, base critic
    ConstantActor([-1.0]),
    LinearValue([0.0, 0.0], bias=1.0),  # alternative actor, its critic
    relax=GeometricRelax(p_relax=0.8, decay=0.7),
    generator=torch.Generator().manual_seed(0),
)
# three envs with episodes of 4, 6 and 9 steps; the module's state resets with each one
env = TransformedEnv(MockEnv([4, 6, 9]), Compose(InitTracker(), policy.make_tensordict_primer()))
collector = Collector(env, policy, frames_per_batch=30, total_frames=60, auto_register_policy_transforms=False)
for batch in collector:
    state = batch["multicalf"]
    print("step      ", state["step"][0].flatten().tolist())
    print("use_base  ", state["use_base"][0].flatten().int().tolist())
    print("base actions per env in this batch:", state["use_base"].sum((1, 2)).tolist())
collector.shutdown()

# %%
# ``rho_t`` decays per env and restarts with each episode, so the expected number of base
# actions per episode is at most ``relax.total()``:
print(policy.relax.total())
