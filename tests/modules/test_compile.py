"""MultiCALFModule under torch.compile(fullgraph=True): same outputs as eager, also inside a Collector."""

from __future__ import annotations

import pytest
import torch
import torch._inductor.config as inductor_config
from torchrl.collectors import Collector
from torchrl.envs import Compose, ExplorationType, InitTracker, TransformedEnv, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.keys import STATE_KEYS
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

MODES = [ExplorationType.DETERMINISTIC, ExplorationType.RANDOM]


@pytest.fixture(autouse=True)
def _same_random_numbers_as_eager(monkeypatch):
    # inductor's own RNG differs from eager's; fall back to eager's so RANDOM sampling can be compared
    monkeypatch.setattr(inductor_config, "fallback_random", True)
    torch._dynamo.reset()


def compare_along_rollout(policy, env, mode, steps):
    """Runs eager along a rollout and the compiled module on each recorded input; outputs must agree."""
    compiled = torch.compile(policy, fullgraph=True)
    with set_exploration_type(mode), torch.no_grad():
        torch.manual_seed(0)
        ro = env.rollout(steps, policy, break_when_any_done=False)
        assert ro["is_init"][..., 1:, :].any(), "the rollout must contain resets"
        inputs = ro.select(*policy.in_keys, strict=False)
        for t in range(steps):
            step_in = inputs[..., t].clone()
            torch.manual_seed(t)
            ref = policy(step_in.clone())
            torch.manual_seed(t)
            out = compiled(step_in.clone())
            assert torch.equal(out["multicalf", "use_base"], ref["multicalf", "use_base"]), t
            torch.testing.assert_close(out["action"], ref["action"], rtol=1e-5, atol=1e-5)
            for name in STATE_KEYS:
                torch.testing.assert_close(out["next", "multicalf", name], ref["next", "multicalf", name])
    return ro


@pytest.mark.parametrize("mode", MODES)
def test_mock_agents_two_batch_shapes(mode):
    policy = MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([1.0, 0.0]),
        ConstantActor([-1.0]),
        LinearValue([0.0, 0.0]),
        relax=GeometricRelax(0.9, 0.9),
        seed=1,
    )
    for lengths in ([3, 5], [2, 4, 3]):
        env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), policy.make_tensordict_primer()))
        ro = compare_along_rollout(policy, env, mode, steps=8)
        assert ro["multicalf", "use_base"].any()


@pytest.mark.parametrize("mode", MODES)
def test_shipped_hopper_pair_two_batch_shapes(mode):
    policy = MultiCALFModule(
        *load_td3("checkpoints/hopper-v5/td3.pt"), *load_ppo("checkpoints/hopper-v5/ppo.pt"), seed=2
    )
    for num_envs in (1, 3):
        env = make_gym_env(
            "Hopper-v5", num_envs=num_envs, max_episode_steps=6, extra_transforms=[policy.make_tensordict_primer()]
        )
        compare_along_rollout(policy, env, mode, steps=14)
        env.close()


def test_through_collector_compile_policy():
    policy = MultiCALFModule(
        ConstantActor([1.0]), LinearValue([1.0, 0.0]), ConstantActor([-1.0]), LinearValue([0.0, 0.0]), seed=0
    )
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
    collector = Collector(
        env,
        policy,
        frames_per_batch=20,
        total_frames=40,
        compile_policy={"fullgraph": True},
        auto_register_policy_transforms=False,
    )
    batches = list(collector)
    collector.shutdown()
    # the same collection with the eager module
    eager = Collector(env, policy, frames_per_batch=20, total_frames=40, auto_register_policy_transforms=False)
    ref = list(eager)
    eager.shutdown()
    for b, r in zip(batches, ref, strict=True):
        assert torch.equal(b["action"], r["action"])
        assert torch.equal(b["multicalf", "use_base"], r["multicalf", "use_base"])
    assert torch.cat([b["multicalf", "use_base"] for b in batches]).any()
