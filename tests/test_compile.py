"""compile_policy and policy_guard_filter: lean guards, same outputs as eager, recompiles where it must."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from tensordict.nn import InteractionType
from torchrl.envs import Compose, ExplorationType, InitTracker, TransformedEnv, set_exploration_type

from torchrl_multicalf import GeometricRelax, compile_policy, policy_guard_filter
from torchrl_multicalf.keys import STATE_KEYS
from torchrl_multicalf.testing import MockEnv

from .modules.test_compile import (
    MODES,
    assert_same_step,
    call_seeded,
    compare_along_rollout,
    hopper_policy,
    mock_policy,
    rollout_inputs,
)

pytestmark = pytest.mark.usefixtures("eager_random_numbers")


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
    td = rollout_inputs(policy, _hopper_env(policy, 1), 3)[0][..., 0].clone()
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
    for lengths in ([3, 5], [2, 4, 3], [3, 5]):  # back to the first shape: its graph is reused
        env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), policy.make_tensordict_primer()))
        compare_along_rollout(policy, env, mode, 8, compiled=compiled)


@pytest.mark.parametrize("mode", MODES)
def test_lean_compiled_hopper_pair_matches_eager(mode):
    policy = hopper_policy()
    env = _hopper_env(policy, 3)
    compare_along_rollout(policy, env, mode, 7, compiled=compile_policy(policy))
    env.close()


def test_switching_the_exploration_type_compiles_again():
    # always the alternative: its action shows the exploration type
    policy = hopper_policy(relax=GeometricRelax(0.0, 0.5), seed=0)
    compiled = compile_policy(policy)
    td = rollout_inputs(policy, _hopper_env(policy, 2), 3)[0][..., 1].clone()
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
    step = rollout_inputs(policy, env, 6)[0][..., 2]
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


def test_bad_arguments():
    with pytest.raises(TypeError, match="policy must be an nn.Module; got function"):
        compile_policy(lambda td: td)
    with pytest.raises(ValueError, match=r"options\['guard_filter_fn'\] was given with lean_guards=True"):
        compile_policy(mock_policy(), options={"guard_filter_fn": policy_guard_filter})
