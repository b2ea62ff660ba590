"""
Guard exploration while TD3 learns
==================================

A robot must not run away while its policy is still training. Multi-CALF can guard the
exploration itself: make :class:`~torchrl_multicalf.MultiCALFModule` the collector's policy, with
the TD3 actor being trained (and its exploration noise) as the *base*, TD3's own twin critic as the
base critic, and a certified controller as the *alternative*. The alternative's goal-reaching
guarantee then holds in every training episode, whatever the half-trained actor proposes.

This tutorial does it on the double integrator of the guarantee checks, with the LQR controller
and its exact cost-to-go as the alternative, in a few thousand frames and small networks so that
it runs in seconds. The full experiment (3 seeds, plain against guarded, module and transform
modes, Pendulum-v1 too) is ``studies/guarded_training/run.py``; its results are in
``docs/results/guarded_training.md``.
"""

# sphinx_gallery_thumbnail_path = "results/guarded_training/learning_curves.png"

import torch
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule, TwinQValue
from torchrl_multicalf.agents import make_td3_actor, make_td3_exploration, make_td3_loss, make_td3_qvalue
from torchrl_multicalf.controllers.lqr import LQRController, lqr_gain
from torchrl_multicalf.controllers.quadratic_value import QuadraticValue
from torchrl_multicalf.envs.episode_max import EpisodeMax
from torchrl_multicalf.envs.linear_system import double_integrator, make_linear_system_env

torch.manual_seed(0)
torch.set_num_threads(1)

# %%
# The task and the certified alternative
# --------------------------------------
# ``x' = A x + B u + w`` with bounded noise, 100-step episodes, the goal set the ball of radius 0.1.
# The LQR gain and the Riccati matrix ``P`` come in closed form; ``-x'Px`` is the LQR's cost-to-go,
# the alternative's critic. :class:`~torchrl_multicalf.envs.episode_max.EpisodeMax` records each
# episode's worst distance from the goal set.

A, B = double_integrator(0.1)
K, P = lqr_gain(A, B, R=torch.eye(1, dtype=torch.float64) * 0.1)
lqr, lqr_value = LQRController(K), QuadraticValue(P)


def make_env(seed):
    env = make_linear_system_env(max_episode_steps=100, seed=seed, u_max=10.0)
    env.append_transform(EpisodeMax("goal_distance"))
    return env


# %%
# TD3, and the guard around its exploring actor
# ---------------------------------------------
# ``TwinQValue.from_td3_loss(loss, live=True)`` reads the critic parameters that ``TD3Loss`` trains, and
# the base is the very actor module the optimiser updates: the guard always acts with the current
# weights, there is no copy to refresh.


def make_td3(env):
    spec = env.action_spec_unbatched
    actor = make_td3_actor(2, spec, hidden_sizes=(64, 64))
    loss, updater = make_td3_loss(actor, make_td3_qvalue(2, 1, hidden_sizes=(64, 64)), spec)
    explore = make_td3_exploration(actor, spec, sigma=0.1)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-4)
    return actor, explore, loss, updater, opt


def train(guarded: bool, frames: int = 2_000, seed: int = 0):
    torch.manual_seed(seed)
    env = make_env(seed)
    actor, explore, loss, updater, opt = make_td3(env)
    policy, relax = explore, None
    if guarded:
        relax = GeometricRelax(p_relax=0.8, decay=0.99)
        policy = MultiCALFModule(
            explore, TwinQValue.from_td3_loss(loss, live=True), lqr, lqr_value, relax=relax, seed=0
        )
        env.append_transform(policy.make_tensordict_primer())  # v-dagger and the step counter, reset per episode
    collector = Collector(env, policy, frames_per_batch=100, total_frames=frames)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(frames), batch_size=64)
    episodes = []
    for i, batch in enumerate(collector):
        buffer.extend(batch)  # "action" is what was executed: TD3 learns from it
        done = batch["next", "done"].squeeze(-1)
        episodes.append(
            {
                "worst": batch["next", "episode_max_goal_distance"][done].max().item(),
                "in_goal": bool((batch["next", "goal_distance"][done] == 0).all()),
                "base": int(batch["multicalf", "use_base"].sum()) if guarded else None,
            }
        )
        if i >= 2:  # a few episodes of data first
            for _ in range(50):
                sample = buffer.sample()
                q_loss, _ = loss.value_loss(sample)
                a_loss, _ = loss.actor_loss(sample)
                (q_loss + a_loss).backward()
                opt.step()
                opt.zero_grad()
                updater.step()
    collector.shutdown()
    return episodes, relax, actor


plain, _, plain_actor = train(guarded=False)
guarded, relax, guarded_actor = train(guarded=True)

# %%
# What the guard changed during training
# --------------------------------------
# Per training episode: did it end in the goal set, and how far from it did it get? The guarded
# episodes keep the LQR's behaviour wherever the base is not taken, and the base acts at most
# ``relax.total()`` times per episode in expectation.

for name, eps in (("plain", plain), ("guarded", guarded)):
    reached = sum(e["in_goal"] for e in eps)
    worst = max(e["worst"] for e in eps)
    print(f"{name:8s} episodes ending in the goal set: {reached}/{len(eps)}, worst distance {worst:.3g}")
print("base actions per guarded episode:", [e["base"] for e in guarded], f"(budget {relax.total():.0f})")

# %%
# In the registered experiment (3 seeds, 10,000 frames, 256x256 networks) the same comparison is made
# with the TD3 actor also evaluated alone: see ``docs/results/guarded_training.md``. The same guard
# can sit on the env side instead (``multicalf.mode=transform`` in ``conf/td3_guarded_linear.yaml``),
# for a collector whose policy must stay the plain actor:
# ``env.append_transform(MultiCALFTransform(lqr, TwinQValue.from_td3_loss(loss, live=True), lqr_value))``.

# %%
# And the TD3 actor alone?
# ------------------------
# The guard protects the episodes, not the actor's own learning: TD3 learns from the executed actions,
# most of which are the LQR's. Run each trained actor alone (deterministic) on the same 20 episodes.  Whether the
# guarded actor alone keeps up with the plain one is what the registered experiments measure (see the
# results page); here, compare the first two lines.

eval_env = make_linear_system_env(num_envs=20, max_episode_steps=100, seed=123, u_max=10.0)
for name, actor in (("plain", plain_actor), ("guarded", guarded_actor), ("LQR", lqr)):
    with set_exploration_type(ExplorationType.DETERMINISTIC), torch.no_grad():
        ro = eval_env.rollout(100, actor)
    ret = ro["next", "episode_reward"][:, -1].mean().item()
    reached = int((ro["next", "goal_distance"][:, -1] == 0).sum())
    print(f"{name:8s} alone: return {ret:10.1f}, episodes ending in the goal set {reached}/20")
