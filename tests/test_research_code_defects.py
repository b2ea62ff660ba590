"""Each defect of the authors' research code (see shared STYLE.md) as a test case here."""

from __future__ import annotations

import inspect

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents.loaders import load_td3
from torchrl_multicalf.evaluation import first_episode_stats
from torchrl_multicalf.modules import TwinQValue
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv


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
    # research code: max over the twin critics
    assert inspect.signature(TwinQValue).parameters["reduce"].default == "min"
    assert inspect.signature(load_td3).parameters["reduce"].default == "min"


def test_switching_flags_are_tensordict_entries_not_info_dicts():
    pol = policy()
    env = TransformedEnv(MockEnv([3, 4]), Compose(InitTracker(), pol.make_tensordict_primer()))
    collector = Collector(env, pol, frames_per_batch=8, total_frames=8, auto_register_policy_transforms=False)
    batch = next(iter(collector))
    collector.shutdown()
    assert batch["multicalf", "use_base"].shape == (2, 4, 1)
    assert batch["next", "multicalf", "base_count"].dtype == torch.int64


def test_returns_are_per_episode():
    # research code: "total reward" summed over 1000 steps across auto-resets
    ro = MockEnv([2, 3]).rollout(6, ConstantActor([1.0]), break_when_any_done=False)
    returns, _lengths, _ = first_episode_stats(ro)
    assert returns.tolist() == [2.0, 3.0]
    assert float(ro["next", "reward"].sum()) == 12.0
