"""
Stable-Baselines3 models as branches
====================================

A policy trained with Stable-Baselines3 (SB3) joins Multi-CALF without retraining:
:func:`~torchrl_multicalf.agents.from_sb3` turns a ``TD3``, ``SAC``, ``DDPG``, ``PPO`` or ``A2C``
model (or its ``.zip``) into an ``(actor, value)`` pair of TensorDict modules. The actor returns
exactly ``model.predict(obs, deterministic=True)``; the value is the model's own critic
(``min`` of TD3's twin critics at the actor's action here). It needs the ``sb3`` extra,
``pip install torchrl-multicalf[sb3]``; the core package does not import SB3.

Here an SB3 TD3, trained for a few thousand steps on ``Pendulum-v1``, is the base, and the
energy swing-up controller with its fitted value is the alternative. All three policies run in a
TorchRL :class:`~torchrl.collectors.Collector` from the same 8 initial states.
"""

# sphinx_gallery_thumbnail_path = "results/pairs/pairs_scatter.png"

import tempfile
from pathlib import Path

import numpy as np
import torch
from stable_baselines3 import TD3
from stable_baselines3.common.noise import NormalActionNoise
from torchrl.collectors import Collector
from torchrl.envs import ExplorationType

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents import from_sb3, load_value
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs import make_gym_env

torch.set_num_threads(1)
model = TD3(
    "MlpPolicy",
    "Pendulum-v1",
    policy_kwargs={"net_arch": [64, 64]},
    learning_starts=1000,
    learning_rate=1e-3,
    action_noise=NormalActionNoise(np.zeros(1), np.full(1, 0.1)),
    seed=0,
    device="cpu",
)
model.learn(6000)

# %%
# Loading a ``.zip``
# ------------------
# A saved model is loaded the SB3 way, ``TD3.load(path)``. Given a path, ``from_sb3`` does that
# itself (``algo=`` names the class).
#
# .. warning::
#    SB3's ``load`` unpickles parts of the ``.zip`` (and ``VecNormalize.load`` a whole pickle), and
#    unpickling can run arbitrary code. Load only files you trust, as with any pickle.
#
# Passing the env's specs checks the model against the env: a model trained for another
# observation or action shape, or other action bounds, is refused with both shapes named.

env = make_gym_env("Pendulum-v1", num_envs=8, max_episode_steps=200, seed=0)
with tempfile.TemporaryDirectory() as tmp:
    model.save(Path(tmp) / "td3_pendulum.zip")
    base_actor, base_value = from_sb3(
        Path(tmp) / "td3_pendulum.zip",
        algo="td3",
        observation_spec=env.observation_spec,
        action_spec=env.action_spec,
    )
env.close(raise_if_closed=False)

# %%
# The alternative: the energy controller and the value fitted for it (shipped with the repository).

root = Path.cwd()
while not (root / "checkpoints").is_dir():  # the build runs from docs/
    root = root.parent
alt_value = load_value(root / "checkpoints/pendulum-v1/energy_value.pt")


def combine(relax):
    return MultiCALFModule(base_actor, base_value, EnergySwingUpController(), alt_value, relax=relax, seed=0)


# %%
# Collect one 200-step episode per env with each policy (deterministic, same seed, so the same
# initial states) and compare the returns. The combination is run with two relax schedules:
# :math:`\rho_t = 0.8 \cdot 0.99^t` (the default; :math:`\sum_t \rho_t = 80`, a bound on the expected
# number of base actions per episode) and :math:`0.95 \cdot 0.999^t` (:math:`\sum_t \rho_t = 950`,
# which barely decays within a 200-step episode).


def episode_returns(actor, extra=()):
    env = make_gym_env("Pendulum-v1", num_envs=8, max_episode_steps=200, seed=0, extra_transforms=[*extra])
    collector = Collector(
        env,
        actor,
        frames_per_batch=8 * 200,
        total_frames=8 * 200,
        exploration_type=ExplorationType.DETERMINISTIC,
        auto_register_policy_transforms=False,
    )
    batch = next(iter(collector))
    collector.shutdown()
    return batch["next", "reward"].sum((1, 2)), batch


results, base_share = {}, {}
for name, relax in (("0.8 * 0.99^t", GeometricRelax(0.8, 0.99)), ("0.95 * 0.999^t", GeometricRelax(0.95, 0.999))):
    policy = combine(relax)
    results[f"Multi-CALF, rho_t = {name}"], batch = episode_returns(policy, [policy.make_tensordict_primer()])
    base_share[name] = batch["multicalf", "use_base"].float().mean()
results["SB3 TD3 alone"], _ = episode_returns(base_actor)
results["energy controller alone"], _ = episode_returns(EnergySwingUpController())
print("200-step return, mean (worst) over 8 episodes:")
for name, ret in results.items():
    print(f"  {name:34s} {ret.mean():8.1f} ({ret.min():.1f})")
print("share of steps where the TD3 acted:", {name: f"{share:.0%}" for name, share in base_share.items()})

# %%
# What came out when this page was built is printed above; the TD3 had only 6,000 steps of
# training, so its episodes vary a lot. On the machine where this tutorial was written, the
# default schedule gave the base about a fifth of the steps and a *lower* mean return than either
# policy alone (switching between two controllers mid-swing can cost more than either loses), but a
# better worst episode than the TD3's; the slower schedule let the TD3 act most of the time and
# gave a higher mean and a better worst episode than either alone. The relax schedule is the knob:
# it bounds how long the base may act before the alternative's guarantee takes over.
#
# Other algorithms and ``VecNormalize``
# -------------------------------------
# ``from_sb3`` reads SAC's squashed Gaussian (the deterministic action is its rescaled
# ``tanh(mean)``), DDPG's first critic, and PPO/A2C's ``predict_values``; ``reduce="mean"`` or
# ``"max"`` combines TD3/SAC's twin critics otherwise. A model trained on a ``VecNormalize`` env
# needs its statistics: ``from_sb3(model, vec_normalize="vecnormalize.pkl")`` puts the same frozen
# normalisation in front of both modules, so they read the env's raw observation.
