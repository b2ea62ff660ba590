"""
The env-side transform: a safety layer around any policy
========================================================

:class:`~torchrl_multicalf.MultiCALFTransform` applies the Multi-CALF rule inside the env. The
collector's policy stays whatever you train (here a fixed "reckless" actor); the transform runs the
alternative actor and both critics before every step, executes the base proposal or the
alternative's action, and records the *executed* action under ``"action"`` (so an off-policy
learner trains on what really happened) with the proposal under ``("next", "multicalf", "action_base")``.
Like every observation an env step produces, the decision of step ``t`` is in that step's
``"next"`` entry (and, after ``step_mdp``, at the root of step ``t + 1``).
"""

# sphinx_gallery_thumbnail_path = "results/hopper/policy_states.png"

from torchrl.envs import Compose, InitTracker, TransformedEnv, check_env_specs

from torchrl_multicalf import GeometricRelax, MultiCALFTransform
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

safety = MultiCALFTransform(
    ConstantActor([-1.0]),  # alternative actor
    LinearValue([1.0, 0.0, 0.0], bias=1.0, in_keys=["observation", "action"]),  # base critic Q(s, a)
    LinearValue([0.0, 0.0], bias=1.0),  # alternative critic V(s)
    relax=GeometricRelax(p_relax=0.9, decay=0.6),
    seed=1,  # counter-based coins: the same decisions in any process layout
)
env = TransformedEnv(MockEnv([5, 8]), Compose(InitTracker(), safety))
check_env_specs(env)

reckless = ConstantActor([1.0])
rollout = env.rollout(8, reckless, break_when_any_done=False)
decisions = rollout["next", "multicalf"]
print("proposed:", decisions["action_base"][0].flatten().tolist())
print("executed:", rollout["action"][0].flatten().tolist())
print("rho_t:   ", [round(r, 3) for r in decisions["rho"][0].flatten().tolist()])

# %%
# The state (``v_dagger_*``, ``step``, ``base_count``) lives under ``("next", "multicalf")`` and
# resets with each sub-env's episode; the second env's episode is longer, so its counter keeps going:
print(rollout["next", "multicalf", "step"].squeeze(-1).tolist())

# %%
# Unlike :class:`~torchrl.envs.ConditionalPolicySwitch`, which plays extra env steps with another
# policy when a deterministic condition holds on the *next* observation (turn-taking), this
# transform chooses *before* the step, stochastically, with per-episode state, and records the
# executed action.
