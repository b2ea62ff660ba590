"""
The guarantees, observed: a linear system with a closed-form certificate
========================================================================

The alternative policy carries the guarantee; Multi-CALF lets the base act only finitely often.
On a double integrator with bounded noise and an LQR alternative, the certificate
:math:`\\beta(d, t)` is known in closed form
(:class:`~torchrl_multicalf.modules.lqr.LQRCertificate`), so the bounds can be compared with
observed runs. The base here steers to a *wrong* point, and its critic keeps telling the rule
that it is improving: the stress case.
"""

import torch
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.envs.linear_system import LinearSystemEnv, double_integrator
from torchrl_multicalf.guarantees import reaching_times
from torchrl_multicalf.modules.lqr import LQRCertificate, LQRController, QuadraticValue, lqr_gain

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
