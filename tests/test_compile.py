"""compile_policy and policy_guard_filter: lean guards, same outputs as eager, recompiles where it must."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
import torch._inductor.config as inductor_config
from tensordict.nn import InteractionType
from torchrl.collectors import Collector
from torchrl.envs import Compose, ExplorationType, InitTracker, TransformedEnv, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule, compile_policy, compile_settings, policy_guard_filter
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.keys import STATE_KEYS
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

MODES = [ExplorationType.DETERMINISTIC, ExplorationType.RANDOM]


@pytest.fixture(autouse=True)
def _same_random_numbers_as_eager(monkeypatch):
    # inductor's own RNG differs from eager's; fall back to eager's so RANDOM sampling can be compared
    monkeypatch.setattr(inductor_config, "fallback_random", True)
    torch._dynamo.reset()


def mock_policy(**kwargs) -> MultiCALFModule:
    return MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([1.0, 0.0]),
        ConstantActor([-1.0]),
        LinearValue([0.0, 0.0]),
        relax=GeometricRelax(0.9, 0.9),
        seed=1,
        **kwargs,
    )


def hopper_policy() -> MultiCALFModule:
    return MultiCALFModule(*load_td3("checkpoints/hopper-v5/td3.pt"), *load_ppo("checkpoints/hopper-v5/ppo.pt"), seed=2)


def assert_same_step(out, ref):
    assert torch.equal(out["multicalf", "use_base"], ref["multicalf", "use_base"])
    torch.testing.assert_close(out["action"], ref["action"], rtol=1e-5, atol=1e-5)
    for name in STATE_KEYS:
        torch.testing.assert_close(out["next", "multicalf", name], ref["next", "multicalf", name])


def rollout_inputs(policy, env, steps):
    torch.manual_seed(0)
    ro = env.rollout(steps, policy, break_when_any_done=False)
    assert ro["is_init"][..., 1:, :].any(), "the rollout must contain resets"
    return ro.select(*policy.in_keys, strict=False)


def call_seeded(fn, td, seed):
    torch.manual_seed(seed)
    return fn(td.clone())


def test_filter_keeps_tensors_globals_and_the_exploration_type():
    entries = [
        SimpleNamespace(guard_type="TENSOR_MATCH", name="tensordict._tensordict['observation']", value=None),
        SimpleNamespace(guard_type="GLOBAL_STATE", name="", value=None),
        SimpleNamespace(guard_type="SHAPE_ENV", name="", value=None),
        SimpleNamespace(guard_type="EQUALS_MATCH", name="self._bases[0].in_keys", value=["observation"]),
        SimpleNamespace(guard_type="TYPE_MATCH", name="self._rule", value=None),
        SimpleNamespace(guard_type="ID_MATCH", name="G['m']._interaction_type._mode", value=None),
        SimpleNamespace(guard_type="CONSTANT_MATCH", name="x", value=InteractionType.RANDOM),
        SimpleNamespace(guard_type="CONSTANT_MATCH", name="self._rule.nu", value=0.01),
    ]
    assert policy_guard_filter(entries) == [True, True, True, False, False, True, True, False]


def test_filter_drops_most_guards_of_the_hopper_pair_and_keeps_every_input():
    policy = hopper_policy()
    seen = []

    def recording(entries):
        keep = policy_guard_filter(entries)
        seen.extend(zip(entries, keep, strict=True))
        return keep

    compiled = compile_policy(policy, lean_guards=False, options={"guard_filter_fn": recording})
    td = rollout_inputs(policy, _hopper_env(policy, 1), 3)[..., 0].clone()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        compiled(td)
    kept = [e for e, k in seen if k]
    assert len(kept) < 0.1 * len(seen), (len(kept), len(seen))
    kept_inputs = {e.name for e in kept if e.guard_type == "TENSOR_MATCH" and e.name.startswith("tensordict")}
    expected = {"tensordict._tensordict['observation']", "tensordict._tensordict['is_init']"} | {
        f"tensordict._tensordict['multicalf']._tensordict['{name}']" for name in STATE_KEYS
    }
    assert kept_inputs == expected
    assert any("interaction_type" in e.name for e in kept)


def _hopper_env(policy, num_envs):
    from torchrl_multicalf.envs import make_gym_env

    return make_gym_env(
        "Hopper-v5", num_envs=num_envs, max_episode_steps=2, extra_transforms=[policy.make_tensordict_primer()]
    )


@pytest.mark.parametrize("mode", MODES)
def test_lean_compiled_mock_agents_match_eager_at_two_batch_shapes(mode):
    policy = mock_policy()
    compiled = compile_policy(policy)
    with set_exploration_type(mode), torch.no_grad():
        for lengths in ([3, 5], [2, 4, 3], [3, 5]):
            env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), policy.make_tensordict_primer()))
            inputs = rollout_inputs(policy, env, 8)
            for t in range(8):
                step = inputs[..., t]
                assert_same_step(call_seeded(compiled, step, t), call_seeded(policy, step, t))


@pytest.mark.parametrize("mode", MODES)
def test_lean_compiled_hopper_pair_matches_eager(mode):
    policy = hopper_policy()
    compiled = compile_policy(policy)
    env = _hopper_env(policy, 3)
    with set_exploration_type(mode), torch.no_grad():
        inputs = rollout_inputs(policy, env, 7)
        for t in range(7):
            step = inputs[..., t]
            assert_same_step(call_seeded(compiled, step, t), call_seeded(policy, step, t))
    env.close()


def test_switching_the_exploration_type_compiles_again():
    policy = MultiCALFModule(
        *load_td3("checkpoints/hopper-v5/td3.pt"),
        *load_ppo("checkpoints/hopper-v5/ppo.pt"),
        relax=GeometricRelax(0.0, 0.5),  # always the alternative: its action shows the exploration type
        seed=0,
    )
    compiled = compile_policy(policy)
    td = rollout_inputs(policy, _hopper_env(policy, 2), 3)[..., 1].clone()
    with torch.no_grad():
        outs = {}
        for mode in (ExplorationType.DETERMINISTIC, ExplorationType.RANDOM, ExplorationType.DETERMINISTIC):
            with set_exploration_type(mode):
                out, ref = call_seeded(compiled, td, 5), call_seeded(policy, td, 5)
            assert_same_step(out, ref)
            outs.setdefault(mode, out["action"])
    assert not torch.allclose(outs[ExplorationType.DETERMINISTIC], outs[ExplorationType.RANDOM])


def test_grad_mode_and_weight_updates_are_seen():
    policy = mock_policy()
    compiled = compile_policy(policy)
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
    inputs = rollout_inputs(policy, env, 6)
    step = inputs[..., 2]
    with torch.no_grad():
        before = compiled(step.clone())
    assert before["multicalf", "value_base"].flatten().tolist() == [2.0, 2.0]
    # the base critic's weights change in place (as a load_state_dict or a collector weight sync does)
    policy.base_value.module.weight.mul_(-2.0)
    with torch.no_grad():
        after = compiled(step.clone())
    assert after["multicalf", "value_base"].flatten().tolist() == [-4.0, -4.0]
    assert_same_step(after, policy(step.clone()))
    with torch.enable_grad():  # another global state: compiles again, same values
        assert_same_step(compiled(step.clone()), policy(step.clone()))


def test_through_a_collector_with_the_filter():
    policy = mock_policy()
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
    batches = []
    for settings in (compile_settings(), False):
        collector = Collector(
            env,
            policy,
            frames_per_batch=20,
            total_frames=40,
            compile_policy=settings,
            auto_register_policy_transforms=False,
        )
        batches.append(torch.cat([b["action"] for b in collector]))
        collector.shutdown()
    assert torch.equal(batches[0], batches[1])


def test_bad_arguments():
    with pytest.raises(TypeError, match="policy must be an nn.Module; got function"):
        compile_policy(lambda td: td)
    with pytest.raises(ValueError, match=r"options\['guard_filter_fn'\] was given with lean_guards=True"):
        compile_policy(mock_policy(), options={"guard_filter_fn": policy_guard_filter})
