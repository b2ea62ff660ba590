"""EpisodeMax: the running maximum over the episode, initial state included, restarting per sub-env at resets."""

from __future__ import annotations

import torch
from tensordict import TensorDict
from torchrl.envs import StepCounter, TransformedEnv, check_env_specs
from torchrl.envs.utils import step_mdp

from torchrl_multicalf.envs.episode_max import EpisodeMax
from torchrl_multicalf.envs.linear_system import LinearSystemEnv


def env(batch=2, steps=4):
    e = TransformedEnv(LinearSystemEnv(batch_size=[batch], w_max=0.0), StepCounter(steps))
    e.append_transform(EpisodeMax())
    e.set_seed(0)
    return e


def test_specs_and_default_key():
    e = env()
    check_env_specs(e)
    assert "episode_max_goal_distance" in e.observation_spec.keys()
    assert EpisodeMax(("agent", "goal_distance")).out_keys == [("agent", "episode_max_goal_distance")]


def test_running_max_over_episodes_with_resets():
    # a constant push away from the origin: d grows, then the episode restarts after 4 steps
    e = env(batch=2, steps=4)
    push = TensorDict(action=torch.tensor([[10.0], [-10.0]]), batch_size=[2])
    ro = e.rollout(10, lambda td: td.update(push), break_when_any_done=False)
    d0, d = ro["goal_distance"][..., 0], ro["next", "goal_distance"][..., 0]
    m = ro["next", "episode_max_goal_distance"][..., 0]
    expected = torch.empty_like(m)
    for b in range(2):
        for t in range(10):
            start = t - t % 4  # StepCounter(4) restarts the episode every 4 steps
            expected[b, t] = torch.maximum(d0[b, start], d[b, start : t + 1].max())
    assert torch.equal(m, expected)
    # each episode's first root entry is its initial state's distance
    assert torch.equal(ro["episode_max_goal_distance"][:, [0, 4, 8], 0], d0[:, [0, 4, 8]])


def test_partial_reset_keeps_the_other_envs_maximum():
    e = env(batch=2, steps=100)
    td = step_mdp(e.step(e.reset().set("action", torch.full((2, 1), 10.0))))
    td["episode_max_goal_distance"] = torch.tensor([[99.0], [98.0]])  # a previous maximum above any distance here
    td["_reset"] = torch.tensor([[True], [False]])
    out = e.reset(td)
    assert out["episode_max_goal_distance"].flatten().tolist() == [out["goal_distance"][0].item(), 98.0]
    # and the step after takes the maximum with what the env had
    nxt = e.step(out.set("action", torch.zeros(2, 1)))["next"]
    assert nxt["episode_max_goal_distance"][1].item() == 98.0
    assert nxt["episode_max_goal_distance"][0].item() == max(
        out["goal_distance"][0].item(), nxt["goal_distance"][0].item()
    )
