"""
The guarantees, observed: a linear system and Pendulum
======================================================

The alternative policy carries the guarantee; Multi-CALF lets the base act only finitely often.
On a double integrator with bounded noise and an LQR alternative, the certificate
:math:`\\beta(d, t)` is known in closed form
(:class:`~torchrl_multicalf.controllers.lqr_certificate.LQRCertificate`), so the bounds can be compared with
observed runs. The base here steers to a *wrong* point, and its critic keeps telling the rule
that it is improving: the stress case.
"""

# sphinx_gallery_thumbnail_path = "results/guarantees/linear_lambda0.99/reaching_time_cdf.png"

from pathlib import Path

import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents.loaders import load_value
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.controllers.lqr import LQRController, lqr_gain
from torchrl_multicalf.controllers.lqr_certificate import LQRCertificate
from torchrl_multicalf.controllers.quadratic_value import QuadraticValue
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.goal_distance import BoxGoalDistance
from torchrl_multicalf.envs.linear_system import LinearSystemEnv, double_integrator
from torchrl_multicalf.evaluation.guarantees import reaching_times

A, B = double_integrator(0.1)
K, P = lqr_gain(A, B, R=torch.eye(1, dtype=torch.float64) * 0.1)
target = torch.tensor([1.0, 0.0])


class WrongTarget(LQRController):
    def forward(self, td):
        td.set("action", -((td.get("observation") - target) @ self.K.T))
        return td


relax = GeometricRelax(p_relax=0.8, decay=0.9)
policy = MultiCALFModule(
    WrongTarget(K),
    QuadraticValue(P, center=target),  # base: wrong target, its own optimistic critic
    LQRController(K),
    QuadraticValue(P),  # alternative: LQR to the origin, V = -x'Px
    relax=relax,
    monotone_guard=True,
    generator=torch.Generator().manual_seed(0),
)
env = TransformedEnv(
    LinearSystemEnv(batch_size=[256], w_max=0.002, goal_radius=0.1),
    Compose(InitTracker(), policy.make_tensordict_primer()),
)
env.set_seed(0)
with torch.no_grad():
    ro = env.rollout(300, policy)
d = ro["next", "goal_distance"].squeeze(-1)
counts = ro["multicalf", "use_base"].sum((1, 2))
print(f"in G at the end: {int((d[:, -1] == 0).sum())}/256 episodes")
print(
    f"base actions per episode: mean {counts.float().mean():.2f}, max {int(counts.max())}; "
    f"relax.total() = {relax.total():.1f}"
)

# %%
# How to choose ``p_relax`` and ``lambda`` for a budget of base actions: ``relax.total()`` is the
# expected number of base actions when the base always looks better (``p_relax / (1 - lambda)``),
# and ``relax.survival(t)`` is the probability that the base never acts again after step ``t``.
for p, lam in [(0.8, 0.9), (0.8, 0.99), (0.2, 0.99)]:
    r = GeometricRelax(p, lam)
    print(f"p_relax={p}, lambda={lam}: total={r.total():6.1f}, P(no base action after t=50) = {r.survival(50):.3f}")

# %%
# The alternative's certificate: every trajectory of the LQR loop satisfies
# ``d_G(x_t) <= beta(d_0, t)``, and ``tau_f`` is the step after which the bound stays below ``d*``.
cert = LQRCertificate(A, B, K, w_max=0.002, goal_radius=0.1)
T = reaching_times(d, 0.02)
print(
    f"tau_f(d_max=1.5, d*=0.02) = {cert.tau_f(1.5, 0.02)} steps; observed reaching times "
    f"(Multi-CALF, d*=0.02): median {int(T.median())}, max {int(T.max())}"
)

# %%
# Pendulum-v1: the energy swing-up controller as the alternative
# --------------------------------------------------------------
# On Pendulum there is no closed-form certificate, but the mechanism is the same. The alternative is
# :class:`~torchrl_multicalf.controllers.energy_swing_up.EnergySwingUpController` with its fitted value
# (shipped, ``scripts/fit_value.py``); the base is a controller that pumps energy *away* from upright,
# with a critic that praises exactly that. ``BoxGoalDistance`` logs the distance to the goal box.


root = Path.cwd()
while not (root / "checkpoints").is_dir():  # the build runs from docs/
    root = root.parent
value = load_value(root / "checkpoints/pendulum-v1/energy_value.pt")


class AntiSwing(EnergySwingUpController):
    def forward(self, td):
        obs = td.get("observation")
        td.set("action", self.gain * torch.sign(obs[..., 2:3] * self.energy(obs) + 1e-6))
        return td


class Praise(torch.nn.Module):  # the bad base's critic: the negated alternative value
    def forward(self, obs):
        return -value.module(obs)


pendulum_policy = MultiCALFModule(
    AntiSwing(gain=2.0),
    TensorDictModule(Praise(), in_keys=["observation"], out_keys=["state_value"]),
    EnergySwingUpController(),
    value,
    relax=GeometricRelax(0.8, 0.99),
    monotone_guard=True,
    generator=torch.Generator().manual_seed(0),
)
goal = BoxGoalDistance([1.0, 0.0, 0.0], [0.05, 0.05, 0.3])
penv = make_gym_env(
    "Pendulum-v1",
    num_envs=8,
    max_episode_steps=400,
    seed=0,
    extra_transforms=[goal, pendulum_policy.make_tensordict_primer()],
    gym_kwargs={"max_episode_steps": 400},
)
with torch.no_grad():
    pro = penv.rollout(400, pendulum_policy, break_when_any_done=False)
pd = pro["next", "goal_distance"].squeeze(-1)
print(
    f"in G at step 400: {int((pd[:, -1] == 0).sum())}/8; base actions per episode:",
    pro["multicalf", "use_base"].sum((1, 2)).tolist(),
)

# %%
# A trained base: TD3 after 20k frames
# ------------------------------------
# The shipped ``checkpoints/pendulum-v1/td3.pt`` was trained with this package's own TD3 script
# (``docs/results/guarantees.md`` has the command). ``load_td3`` returns its actor and the critic
# ``V_b(s) = min_i Q_i(s, pi_b(s))``. Combined with the same energy controller, the guarantee is the
# controller's, and the return is better than the controller's alone over Gymnasium's 200-step
# episode. Both policies start from the same 8 states (same env seed).

from torchrl_multicalf.agents.loaders import load_td3  # noqa: E402


def returns(policy, extra=()):
    env = make_gym_env("Pendulum-v1", num_envs=8, max_episode_steps=200, seed=0, extra_transforms=[*extra])
    with torch.no_grad():
        ro = env.rollout(200, policy, break_when_any_done=False)
    env.close()
    return ro


td3_policy = MultiCALFModule(
    *load_td3(root / "checkpoints/pendulum-v1/td3.pt"),
    EnergySwingUpController(),
    value,
    relax=GeometricRelax(0.8, 0.99),
    generator=torch.Generator().manual_seed(0),
)
combined = returns(td3_policy, [td3_policy.make_tensordict_primer()])
alone = returns(EnergySwingUpController())
print(
    f"200-step return, mean of 8: Multi-CALF (TD3 base) {combined['next', 'reward'].sum((1, 2)).mean():.1f}, "
    f"energy controller alone {alone['next', 'reward'].sum((1, 2)).mean():.1f}; "
    f"base actions per episode: {combined['multicalf', 'use_base'].sum((1, 2)).tolist()}"
)
