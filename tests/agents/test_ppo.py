"""make_ppo_loss: its GAE estimator against the recursion written out, over envs, episode ends and truncations."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_multicalf.agents import make_ppo_actor, make_ppo_loss, make_ppo_value

ENVS, T, OBS = 2, 40, 3


def reference_gae(value, next_value, reward, done, terminated, gamma, lmbda):
    """GAE one step at a time: bootstrap unless terminated, restart the trace at every episode end."""
    adv = torch.zeros_like(reward)
    for e in range(reward.shape[0]):
        running = 0.0
        for t in reversed(range(reward.shape[1])):
            boot = 0.0 if terminated[e, t] else gamma * next_value[e, t]
            delta = reward[e, t] + boot - value[e, t]
            running = delta + (0.0 if done[e, t] else gamma * lmbda * running)
            adv[e, t] = running
    return adv


def test_gae_is_vectorised_and_matches_the_recursion():
    torch.manual_seed(0)
    actor = make_ppo_actor(OBS, Bounded(-1.0, 1.0, shape=(1,)), hidden_sizes=(8,))
    value = make_ppo_value(OBS, hidden_sizes=(8,))
    _, gae = make_ppo_loss(actor, value, gamma=0.9, gae_lambda=0.8)
    assert gae.vectorized is True
    done = torch.zeros(ENVS, T, 1, dtype=torch.bool)
    terminated = torch.zeros_like(done)
    done[0, 9] = terminated[0, 9] = True  # an episode that ends (no bootstrap)
    done[1, 24] = True  # a truncation (bootstrap, then a new trace)
    done[:, -1] = True  # the batch's end, as a collector marks it
    batch = TensorDict(
        observation=torch.randn(ENVS, T, OBS),
        next=TensorDict(
            observation=torch.randn(ENVS, T, OBS),
            reward=torch.randn(ENVS, T, 1),
            done=done,
            terminated=terminated,
            batch_size=[ENVS, T],
        ),
        batch_size=[ENVS, T],
    )
    batch.names = [None, "time"]
    with torch.no_grad():
        out = gae(batch.clone())
        v, v_next = value.module(batch["observation"]), value.module(batch["next", "observation"])
    expected = reference_gae(v, v_next, batch["next", "reward"], done, terminated, 0.9, 0.8)
    torch.testing.assert_close(out["advantage"], expected, rtol=0, atol=1e-5)
    torch.testing.assert_close(out["value_target"], expected + v, rtol=0, atol=1e-5)
