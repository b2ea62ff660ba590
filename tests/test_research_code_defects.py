"""Each defect of the authors' research code (see shared STYLE.md) as a test case here."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents.loaders import load_td3
from torchrl_multicalf.evaluation.episodes import first_episode_stats
from torchrl_multicalf.modules import TwinQValue
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

TD3_CHECKPOINT = Path(__file__).resolve().parents[1] / "checkpoints" / "hopper-v5" / "td3.pt"


def policy(relax=None, base_w=(1.0, 0.0), base_b=1.0, alt_w=(0.0, 0.0), alt_b=1.0, seed=0):
    return MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue(list(base_w), bias=base_b),
        ConstantActor([-1.0]),
        LinearValue(list(alt_w), bias=alt_b),
        relax=relax or GeometricRelax(0.8, 0.5),
        generator=torch.Generator().manual_seed(seed),
    )


def rollout(pol, lengths, steps):
    env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), pol.make_tensordict_primer()))
    return env.rollout(steps, pol, break_when_any_done=False)


def test_relax_probability_is_per_env_and_restarts_with_each_episode():
    # research code: one rho for all sub-envs, decayed per *vector* step
    ro = rollout(policy(), [2, 5], 6)
    rho = ro["multicalf", "rho"].squeeze(-1).double()
    assert rho[0].tolist() == pytest.approx([0.8, 0.4, 0.8, 0.4, 0.8, 0.4], rel=1e-6)
    assert rho[1].tolist() == pytest.approx([0.8, 0.4, 0.2, 0.1, 0.05, 0.8], rel=1e-6)


def test_reference_values_reset_after_auto_reset():
    # research code: v† kept across a sub-env's auto-reset
    ro = rollout(policy(base_w=(2.0, 0.0), base_b=3.0), [3, 4], 8)
    starts = ro["is_init"].squeeze(-1)
    v_dagger = ro["next", "multicalf", "v_dagger_base"].squeeze(-1)
    # at every episode start v† := V_b(S0) = 3 (t = 0), not the value reached before the reset
    assert v_dagger[starts].tolist() == [3.0] * int(starts.sum())
    assert float(v_dagger.max()) > 3.0


def test_negative_values_do_not_flip_the_rule():
    # research code: divides by v†, so with negative values the "better" critic loses.
    # Base climbs from -10 by +2 per step (20% of |v†|), the alternative by +1 (10%).
    pol = policy(relax=GeometricRelax(1.0, 0.999), base_w=(2.0, 0.0), base_b=-10.0, alt_w=(1.0, 0.0), alt_b=-10.0)
    ro = rollout(pol, [4], 4)
    assert ro["multicalf", "use_base"].squeeze(-1).tolist()[0][1:] == [True, True, True]
    pol_paper = MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([2.0, 0.0], bias=-10.0),
        ConstantActor([-1.0]),
        LinearValue([1.0, 0.0], bias=-10.0),
        relax=GeometricRelax(1.0, 0.999),
        improvement="paper",
    )
    assert not rollout(pol_paper, [4], 4)["multicalf", "use_base"].any()


def test_twin_critics_combined_with_min_by_default():
    # research code: max over the twin critics. Two critics of one state-action: Q1 = a + o0 = 3, Q2 = 3a + o1 = 7
    critics = [
        LinearValue([1.0, 1.0, 0.0], in_keys=["action", "observation"]),
        LinearValue([3.0, 0.0, 1.0], in_keys=["action", "observation"]),
    ]
    td = TensorDict(action=torch.tensor([[1.0]]), observation=torch.tensor([[2.0, 4.0]]), batch_size=[1])
    assert TwinQValue(critics)(td)["state_action_value"].tolist() == [[3.0]]


@pytest.mark.skipif(not TD3_CHECKPOINT.is_file(), reason="no shipped TD3 checkpoint")
def test_loaded_td3_value_is_the_min_of_its_critics():
    actor, value = load_td3(TD3_CHECKPOINT)
    td = actor(TensorDict(observation=torch.linspace(-1, 1, 44).reshape(4, 11), batch_size=[4]))
    per_critic = torch.cat([net(td.clone())["state_action_value"] for net in value.qvalue_networks], -1)
    assert per_critic.shape == (4, 2) and bool((per_critic[:, 0] != per_critic[:, 1]).all())
    assert torch.equal(value(td.clone())["state_action_value"], per_critic.amin(-1, keepdim=True))


def test_switching_flags_are_tensordict_entries_not_info_dicts():
    # base V = t + 1 grows, the alternative's V = 1 does not: the base wins the comparison from t = 1 on,
    # when its coin falls below rho_t
    pol = policy()
    env = TransformedEnv(MockEnv([3, 4]), Compose(InitTracker(), pol.make_tensordict_primer()))
    collector = Collector(env, pol, frames_per_batch=16, total_frames=16, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    use_base = batch["multicalf", "use_base"].squeeze(-1)
    assert use_base.shape == (2, 8)
    assert bool(use_base.any()) and not bool(use_base.all())
    # the flag is the action that was executed (base +1, alternative -1), env by env and step by step
    assert torch.equal(batch["action"].squeeze(-1), torch.where(use_base, 1.0, -1.0))
    # and the per-episode counter in the tensordict is its running sum, restarting with each episode
    starts = batch["is_init"].squeeze(-1)
    expected = torch.zeros_like(use_base, dtype=torch.int64)
    for env_i in range(2):
        count = 0
        for t in range(8):
            count = (0 if starts[env_i, t] else count) + int(use_base[env_i, t])
            expected[env_i, t] = count
    assert torch.equal(batch["next", "multicalf", "base_count"].squeeze(-1), expected)


class _StepIndexActor(TensorDictModule):
    """Action t + 1 from the observation [t, x]: reward 1, 2, 3, ... within each episode."""

    def __init__(self) -> None:
        super().__init__(lambda obs: obs[..., :1] + 1.0, in_keys=["observation"], out_keys=["action"])


def test_returns_are_per_episode():
    # research code: "total reward" summed over 1000 steps across auto-resets
    ro = MockEnv([2, 3]).rollout(6, _StepIndexActor(), break_when_any_done=False)
    assert ro["next", "reward"].squeeze(-1).tolist() == [[1.0, 2.0, 1.0, 2.0, 1.0, 2.0], [1.0, 2.0, 3.0, 1.0, 2.0, 3.0]]
    returns, lengths, finished = first_episode_stats(ro)
    assert returns.tolist() == [3.0, 6.0]  # not the sums across episodes, 9 and 12
    assert lengths.tolist() == [2, 3]
    assert finished.tolist() == [True, True]
