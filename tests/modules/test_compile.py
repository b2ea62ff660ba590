"""MultiCALFModule under torch.compile(fullgraph=True): same outputs as eager, also inside a Collector (with all of
Dynamo's guards and with ``compile_settings()``)."""

from __future__ import annotations

import pytest
import torch
from torchrl.collectors import Collector
from torchrl.envs import Compose, ExplorationType, InitTracker, TransformedEnv, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule, compile_settings
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.keys import STATE_KEYS
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

MODES = [ExplorationType.DETERMINISTIC, ExplorationType.RANDOM]


pytestmark = pytest.mark.usefixtures("eager_random_numbers")


def mock_policy(**kwargs) -> MultiCALFModule:
    kwargs.setdefault("relax", GeometricRelax(0.9, 0.9))
    kwargs.setdefault("seed", 1)
    return MultiCALFModule(
        ConstantActor([1.0]), LinearValue([1.0, 0.0]), ConstantActor([-1.0]), LinearValue([0.0, 0.0]), **kwargs
    )


def hopper_policy(**kwargs) -> MultiCALFModule:
    kwargs.setdefault("seed", 2)
    base, alt = load_td3("checkpoints/hopper-v5/td3.pt"), load_ppo("checkpoints/hopper-v5/ppo.pt")
    return MultiCALFModule(*base, *alt, **kwargs)


def rollout_inputs(policy, env, steps):
    """The policy's inputs along an eager rollout that contains resets, ``[*batch, steps]``."""
    torch.manual_seed(0)
    ro = env.rollout(steps, policy, break_when_any_done=False)
    assert ro["is_init"][..., 1:, :].any(), "the rollout must contain resets"
    return ro.select(*policy.in_keys, strict=False), ro


def call_seeded(fn, td, seed):
    torch.manual_seed(seed)
    return fn(td.clone())


def assert_same_step(out, ref):
    assert torch.equal(out["multicalf", "use_base"], ref["multicalf", "use_base"])
    torch.testing.assert_close(out["action"], ref["action"], rtol=1e-5, atol=1e-5)
    for name in STATE_KEYS:
        torch.testing.assert_close(out["next", "multicalf", name], ref["next", "multicalf", name])


def compare_along_rollout(policy, env, mode, steps, compiled=None):
    """Runs eager along a rollout and ``compiled`` (default: ``torch.compile(policy, fullgraph=True)``) on each
    recorded input; outputs must agree."""
    compiled = torch.compile(policy, fullgraph=True) if compiled is None else compiled
    with set_exploration_type(mode), torch.no_grad():
        inputs, ro = rollout_inputs(policy, env, steps)
        for t in range(steps):
            step_in = inputs[..., t]
            assert_same_step(call_seeded(compiled, step_in, t), call_seeded(policy, step_in, t))
    return ro


@pytest.mark.parametrize("mode", MODES)
def test_mock_agents_two_batch_shapes(mode):
    policy = mock_policy()
    for lengths in ([3, 5], [2, 4, 3]):
        env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), policy.make_tensordict_primer()))
        ro = compare_along_rollout(policy, env, mode, steps=8)
        assert ro["multicalf", "use_base"].any()


@pytest.mark.parametrize("mode", MODES)
def test_shipped_hopper_pair_two_batch_shapes(mode):
    policy = hopper_policy()
    for num_envs in (1, 3):
        env = make_gym_env(
            "Hopper-v5", num_envs=num_envs, max_episode_steps=6, extra_transforms=[policy.make_tensordict_primer()]
        )
        compare_along_rollout(policy, env, mode, steps=14)
        env.close()


@pytest.mark.parametrize("settings", [{"fullgraph": True}, compile_settings()], ids=["all guards", "compile_settings"])
def test_through_collector_compile_policy(settings):
    policy = MultiCALFModule(
        ConstantActor([1.0]), LinearValue([1.0, 0.0]), ConstantActor([-1.0]), LinearValue([0.0, 0.0]), seed=0
    )
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
    collector = Collector(
        env,
        policy,
        frames_per_batch=20,
        total_frames=40,
        compile_policy=settings,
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


COIN_MODES = {
    "global RNG": {},
    "seed": {"seed": 1},
    "seed, state_and_index": {"seed": 1, "coin_key": "state_and_index"},
}


@pytest.mark.parametrize("coins", list(COIN_MODES), ids=list(COIN_MODES))
@pytest.mark.parametrize("how", ["torch.compile", "compile_policy"])
def test_one_compiled_policy_at_three_batch_shapes(coins, how):
    # plain torch.compile marks the batch dimension dynamic at the second shape: the coins must trace with a
    # symbolic batch size (torch.rand(shape) did not, for the global RNG)
    from torchrl_multicalf import compile_policy

    policy = mock_policy(**({"seed": None} | COIN_MODES[coins]))
    compiled = torch.compile(policy, fullgraph=True) if how == "torch.compile" else compile_policy(policy)
    for lengths in ([3], [2, 4, 3, 5, 2, 3, 4, 5], [3, 5, 2, 4, 3, 5, 2]):
        env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), policy.make_tensordict_primer()))
        compare_along_rollout(policy, env, ExplorationType.DETERMINISTIC, steps=6, compiled=compiled)


@pytest.mark.parametrize("coins", list(COIN_MODES), ids=list(COIN_MODES))
def test_collectors_of_two_batch_shapes_with_one_policy(coins):
    policy = mock_policy(**({"seed": None} | COIN_MODES[coins]))
    for lengths in ([3, 5], [2, 4, 3]):
        env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), policy.make_tensordict_primer()))
        results = []
        for compile_policy in (compile_settings(), None):
            torch.manual_seed(0)
            collector = Collector(
                env,
                policy,
                frames_per_batch=12 * len(lengths),
                total_frames=12 * len(lengths),
                compile_policy=compile_policy,
                auto_register_policy_transforms=False,
            )
            results.append(next(iter(collector)))
            collector.shutdown()
        assert torch.equal(results[0]["action"], results[1]["action"])
        assert torch.equal(results[0]["multicalf", "use_base"], results[1]["multicalf", "use_base"])


@pytest.mark.parametrize("how", ["torch.compile", "compile_policy"])
def test_generator_coins_refuse_to_compile_naming_seed(how):
    from torchrl_multicalf import compile_policy

    policy = mock_policy(seed=None, generator=torch.Generator().manual_seed(0))
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
    td = env.reset()
    if how == "compile_policy":  # refused up front
        with pytest.raises(ValueError, match=r"generator=.*cannot be compiled.*seed="):
            compile_policy(policy)
    else:  # refused at the first call, with the same advice
        with pytest.raises(Exception, match=r"generator=.*cannot be compiled.*seed="):
            torch.compile(policy, fullgraph=True)(td)
