"""
Bring your own policies: plain PyTorch actor-critics
=====================================================

Multi-CALF needs, per policy, a TensorDict actor (``"observation"`` to ``"action"``) and a critic
with one out-key. Agents trained elsewhere (Stable-Baselines3, CleanRL, your own loop) are usually
plain ``nn.Module`` state dicts; wrapping them takes one
:class:`~tensordict.nn.TensorDictModule` each. Here two small CleanRL-style networks stand in for
loaded weights (``module.load_state_dict(torch.load(path, weights_only=True))`` in practice).
"""

# sphinx_gallery_thumbnail_path = "results/control_tasks/gains.png"

import torch
from tensordict.nn import TensorDictModule
from torch import nn
from torchrl.envs import Compose, ExplorationType, InitTracker, TransformedEnv, set_exploration_type

from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.modules import TwinQValue
from torchrl_multicalf.testing import MockEnv

torch.manual_seed(0)


class Actor(nn.Module):  # CleanRL's deterministic TD3 actor shape: obs -> tanh(action)
    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim, 32), nn.ReLU(), nn.Linear(32, act_dim), nn.Tanh())

    def forward(self, obs):
        return self.net(obs)


class QNet(nn.Module):  # Q(s, a) on the concatenation, as CleanRL and SB3 do
    def __init__(self, obs_dim, act_dim):
        super().__init__()
        self.net = nn.Sequential(nn.Linear(obs_dim + act_dim, 32), nn.ReLU(), nn.Linear(32, 1))

    def forward(self, action, obs):
        return self.net(torch.cat([obs, action], -1))


base_actor = TensorDictModule(Actor(2, 1), in_keys=["observation"], out_keys=["action"])
twin = [TensorDictModule(QNet(2, 1), in_keys=["action", "observation"], out_keys=["q"]) for _ in range(2)]
base_value = TwinQValue(twin, reduce="min")  # SB3's TD3 keeps two critics: use both, take the min

alt_actor = TensorDictModule(Actor(2, 1), in_keys=["observation"], out_keys=["action"])
alt_value = TensorDictModule(
    nn.Sequential(nn.Linear(2, 32), nn.Tanh(), nn.Linear(32, 1)), in_keys=["observation"], out_keys=["state_value"]
)

policy = MultiCALFModule(base_actor, base_value, alt_actor, alt_value)
env = TransformedEnv(MockEnv([6, 6]), Compose(InitTracker(), policy.make_tensordict_primer()))
with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
    rollout = env.rollout(6, policy)
print(rollout["multicalf", "use_base"].squeeze(-1).int().tolist())

# %%
# Notes for real agents:
#
# * SB3 normalises observations with ``VecNormalize``: put the same affine map in front of both
#   modules (:class:`~torchrl_multicalf.agents.observation_normalizer.ObservationNormalizer` with
#   its ``obs_rms.mean`` and ``sqrt(obs_rms.var + eps)``), as ``load_ppo`` does for our PPO.
# * A stochastic SB3/CleanRL PPO actor's deterministic action is its (squashed) mean; wrap the mean
#   head for evaluation, or a :class:`~torchrl.modules.ProbabilisticActor` to honour the exploration type.
# * The value must be the critic of the policy it belongs to: ``Q(s, pi_b(s))`` for TD3 (the module
#   runs the actor first, so the critic sees that action), ``V(s)`` for PPO.
#
# Hand-written branches
# ---------------------
# A custom ``TensorDictModuleBase`` with its own ``forward`` works as a branch as it is: declare
# its ``in_keys`` and ``out_keys``, and the module runs it on that branch's own selection of the
# input. Its output shapes are checked at every call (a value must be ``[*batch, 1]``):

from tensordict.nn import TensorDictModuleBase  # noqa: E402


class Brake(TensorDictModuleBase):  # a hand-written controller: u = -k * velocity
    in_keys, out_keys = ["observation"], ["action"]

    def __init__(self, k):
        super().__init__()
        self.k = k

    def forward(self, tensordict):
        return tensordict.set("action", -self.k * tensordict.get("observation")[..., 1:2])


braking = MultiCALFModule(base_actor, base_value, Brake(0.5), alt_value)
print(braking(env.reset())["action"].squeeze(-1).tolist())

# %%
# Speed: compile it
# -----------------
# For speed, compile the whole policy with :func:`~torchrl_multicalf.compile_policy`: it is
# ``torch.compile(policy, fullgraph=True, dynamic=False)`` that checks, on each call, only the
# guards a policy step depends on (the policy's own attributes, input shapes and dtypes, grad
# mode, the exploration type; :func:`~torchrl_multicalf.policy_guard_filter`) and not the ~1,000
# on TensorDict internals and module globals. Weights are read at every call; changing a setting
# (``nu``, the schedule, the keys) compiles again. The first call compiles (seconds on a CPU, with
# gcc), and each new batch shape or exploration type compiles again. Inside a collector, pass the same settings:
# ``Collector(..., compile_policy=compile_settings())`` (:func:`~torchrl_multicalf.compile_settings`).

from torchrl_multicalf import compile_policy  # noqa: E402

seeded = MultiCALFModule(base_actor, base_value, alt_actor, alt_value, seed=0)  # counter-based coins
compiled = compile_policy(seeded)
with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
    fast, slow = env.rollout(6, compiled), env.rollout(6, seeded)
print(all(torch.equal(fast[key], slow[key]) for key in ("action", ("multicalf", "use_base"))))

# %%
# Deploy it without TorchRL: export
# ---------------------------------
# For a robot or C++, :func:`~torchrl_multicalf.export_policy` writes one step as a ``torch.export``
# program with explicit state: inputs ``(observation, is_init, uniform, *state)``, outputs
# ``(action, use_base, *next_state)``. The caller owns the state (feed ``next_state`` back; the six
# tensors are ``v_dagger_base``, ``v_dagger_alt``, ``step``, ``base_count``, ``value_base_init`` and
# ``episode_key``, each ``[batch, 1]``, the counters and the key int64), marks an episode's first step
# with ``is_init=True`` and draws the coins ``uniform`` in ``[0, 1)``. The batch size is the example's (2 here).

import os  # noqa: E402
import subprocess  # noqa: E402
import sys  # noqa: E402
import tempfile  # noqa: E402

from torchrl_multicalf import export_policy  # noqa: E402

program = export_policy(policy, torch.zeros(2, 2), os.path.join(tempfile.mkdtemp(), "multicalf_step.pt2"))

# %%
# The deployed side imports only ``torch``: here a separate process steps the program six times on
# a hand-written copy of the mock dynamics (observation ``[t, x]``, ``x`` the running sum of the
# actions), carrying the state from step to step.

deployed = """
import sys, torch
step = torch.export.load(sys.argv[1]).module()
coins = torch.Generator().manual_seed(0)
obs = torch.zeros(2, 2)
is_init = torch.ones(2, 1, dtype=torch.bool)
state = [torch.zeros(2, 1), torch.zeros(2, 1), torch.zeros(2, 1, dtype=torch.int64),
         torch.zeros(2, 1, dtype=torch.int64), torch.zeros(2, 1), torch.zeros(2, 1, dtype=torch.int64)]
for t in range(6):
    action, use_base, *state = step(obs, is_init, torch.rand(2, 1, generator=coins), *state)
    print(t, use_base.flatten().int().tolist(), [round(a, 3) for a in action.flatten().tolist()])
    obs = torch.cat([obs[:, :1] + 1, obs[:, 1:] + action], -1)
    is_init = torch.zeros_like(is_init)
print("base actions per env:", state[3].flatten().tolist())
"""
out = subprocess.run([sys.executable, "-c", deployed, str(program)], check=True, capture_output=True, text=True)
print(out.stdout)
