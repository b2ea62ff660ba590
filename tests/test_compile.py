"""torch.compile on Multi-CALF policies: compile_policy and policy_guard_filter (lean guards that still keep two
policies apart, recompiles where a setting, the exploration type or the batch shape changes), the same outputs as eager
(mock agents and the shipped Hopper pair, plain torch.compile and compile_policy, every kind of coins, inside a
Collector), and the coins that cannot be compiled.

Each compile costs 5-25 s on this 2-core CPU: every case below compiles what no other case does."""

from __future__ import annotations

import enum
from types import SimpleNamespace

import pytest
import torch
from tensordict.nn import InteractionType
from torchrl.collectors import Collector
from torchrl.envs import Compose, ExplorationType, InitTracker, TransformedEnv, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule, compile_policy, compile_settings, policy_guard_filter
from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.keys import STATE_KEYS
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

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


def hopper_env(policy, num_envs):
    """Hopper-v5 episodes of 2 steps: a 7-step rollout holds resets."""
    return make_gym_env(
        "Hopper-v5", num_envs=num_envs, max_episode_steps=2, extra_transforms=[policy.make_tensordict_primer()]
    )


COIN_MODES = {
    "global RNG": {},
    "seed": {"seed": 1},
    "seed, observation_and_index": {"seed": 1, "coin_key": "observation_and_index"},
}


def test_filter_keeps_tensors_globals_the_exploration_type_and_the_compiled_object():
    entries = [
        SimpleNamespace(guard_type="TENSOR_MATCH", name="tensordict._tensordict['observation']", value=None),
        SimpleNamespace(guard_type="GLOBAL_STATE", name="", value=None),
        SimpleNamespace(guard_type="SHAPE_ENV", name="", value=None),
        SimpleNamespace(guard_type="EQUALS_MATCH", name="self._bases[0].in_keys", value=["observation"]),
        SimpleNamespace(guard_type="TYPE_MATCH", name="self._rule", value=None),
        SimpleNamespace(guard_type="ID_MATCH", name="G['m']._interaction_type._mode", value=None),
        SimpleNamespace(guard_type="CONSTANT_MATCH", name="x", value=InteractionType.RANDOM),
        SimpleNamespace(guard_type="CONSTANT_MATCH", name="self._rule.nu", value=0.01),
        SimpleNamespace(guard_type="TYPE_MATCH", name="self", value=None),
        SimpleNamespace(guard_type="EMPTY_NN_MODULE_HOOKS_DICT", name="L['self']._forward_hooks", value=None),
        SimpleNamespace(guard_type="NOT_PRESENT_IN_GENERIC_DICT", name="tensordict", value=None),
        SimpleNamespace(guard_type="CLOSURE_MATCH", name="G['TensorDict'].get", value=None),
        SimpleNamespace(guard_type="CONSTANT_MATCH", name="dict(type(self)._modules)", value=None),
        SimpleNamespace(guard_type="TYPE_MATCH", name="selfish", value=None),
    ]
    keep = [True, True, True, True, True, True, True, True, True, True, False, False, False, False]
    assert policy_guard_filter(entries) == keep


def test_the_filter_recognises_this_torchs_guards_on_the_compiled_object():
    from torchrl_multicalf.compile import filter_sees_the_compiled_object

    assert filter_sees_the_compiled_object() is True
    assert "guard_filter_fn" in compile_settings()["options"]


def test_renamed_guards_still_keep_two_policies_apart(monkeypatch):
    # end to end: with the filter blind to the names of this torch, two compiled policies of one class still run
    # their own settings (the fallback keeps Dynamo's guards on them)
    import torchrl_multicalf.compile as compile_module

    monkeypatch.setattr(compile_module, "_on_the_compiled_object", lambda name: False)
    compile_module.filter_sees_the_compiled_object.cache_clear()
    torch._dynamo.reset()
    make = lambda p: MultiCALFModule(  # noqa: E731
        ConstantActor([1.0]),
        LinearValue([1.0, 0.0]),
        ConstantActor([-1.0]),
        LinearValue([0.0, 0.0]),
        relax=GeometricRelax(p, 0.9),
        seed=0,
    )
    never, always = make(0.0), make(1.0)
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), never.make_tensordict_primer()))
    td = env.reset()
    td = env.rand_step(td)  # not an episode start: the base is compared on improvement
    try:
        with pytest.warns(RuntimeWarning, match="does not recognise Dynamo's guard names"):
            settings = compile_settings()
        assert "guard_filter_fn" not in settings.get("options", {})
        with pytest.warns(RuntimeWarning, match="all of Dynamo's guards"):
            out_never = compile_policy(never)(td.clone())
        with pytest.warns(RuntimeWarning, match="all of Dynamo's guards"):
            out_always = compile_policy(always)(td.clone())
    finally:
        compile_module.filter_sees_the_compiled_object.cache_clear()
    assert torch.equal(out_never["multicalf", "rho"], torch.zeros(2, 1))
    assert torch.equal(out_always["multicalf", "rho"], always(td.clone())["multicalf", "rho"])
    assert bool((out_always["multicalf", "rho"] > 0).all())


def test_filter_keeps_the_policys_own_guards_and_drops_tensordict_and_global_ones_on_the_hopper_pair():
    policy = hopper_policy()
    seen = []

    def recording(entries):
        keep = policy_guard_filter(entries)
        seen.extend(zip(entries, keep, strict=True))
        return keep

    compiled = compile_policy(policy, lean_guards=False, options={"guard_filter_fn": recording})
    td = rollout_inputs(policy, hopper_env(policy, 1), 3)[0][..., 0].clone()
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        compiled(td)
    kept = [e for e, k in seen if k]
    assert len(kept) < 0.5 * len(seen), (len(kept), len(seen))
    assert all(k for e, k in seen if e.name == "self" or e.name.startswith(("self.", "self[")))
    on_the_input = [(e, k) for e, k in seen if e.name.startswith("tensordict")]
    assert on_the_input and all(e.guard_type == "TENSOR_MATCH" for e, k in on_the_input if k)
    kept_globals = [
        e for e in kept if e.name.startswith("G[") and e.guard_type not in ("DUPLICATE_INPUT", "TENSOR_MATCH")
    ]
    assert all("interaction_type" in e.name or isinstance(e.value, enum.Enum) for e in kept_globals)
    assert len(kept_globals) < 20 < len([e for e, _ in seen if e.name.startswith("G[")])
    kept_inputs = {e.name for e in kept if e.guard_type == "TENSOR_MATCH" and e.name.startswith("tensordict")}
    expected = {"tensordict._tensordict['observation']", "tensordict._tensordict['is_init']"} | {
        f"tensordict._tensordict['multicalf']._tensordict['{name}']" for name in STATE_KEYS
    }
    assert kept_inputs == expected
    assert any("interaction_type" in e.name for e in kept)


def test_two_compiled_policies_of_one_class_keep_their_own_settings():
    # same class, same shapes, different schedules: each runs a graph traced with its own settings
    always = compile_policy(mock_policy(relax=GeometricRelax(1.0, 0.99)))
    never_policy = mock_policy(relax=GeometricRelax(0.0, 0.5))
    never = compile_policy(never_policy)
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), never_policy.make_tensordict_primer()))
    with torch.no_grad():
        ro_always = env.rollout(6, always, break_when_any_done=False)
        ro_never = env.rollout(6, never, break_when_any_done=False)
    assert ro_always["multicalf", "use_base"].any()
    assert not ro_never["multicalf", "use_base"].any()
    compare_along_rollout(never_policy, env, ExplorationType.DETERMINISTIC, 6, compiled=never)


def test_changing_a_setting_after_compiling_compiles_again():
    policy = mock_policy()
    compiled = compile_policy(policy)
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
    compare_along_rollout(policy, env, ExplorationType.DETERMINISTIC, 6, compiled=compiled)
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]
    policy.rule.options = policy.options.replace(relax=GeometricRelax(0.0, 0.5))  # the base never acts now
    with torch.no_grad():
        ro = env.rollout(6, compiled, break_when_any_done=False)
    assert not ro["multicalf", "use_base"].any()
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] > graphs
    compare_along_rollout(policy, env, ExplorationType.DETERMINISTIC, 6, compiled=compiled)


def test_policies_with_different_settings_count_against_one_recompile_limit():
    # what compile_policy's docstring says: two entries per setting in a rollout with resets (the first step's input
    # lacks the diagnostics; then the input's entries keep their layout: one more would come from a strided state),
    # all on MultiCALFModule.forward, counted by Dynamo's recompile_limit; same settings share; a raised limit
    # compiles them all
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), mock_policy().make_tensordict_primer()))

    def roll(policies):
        with torch.no_grad():
            for policy in policies:
                env.rollout(7, policy, break_when_any_done=False)

    same = [compile_policy(mock_policy(), backend="eager") for _ in range(6)]
    graphs = torch._dynamo.utils.counters["stats"]["unique_graphs"]  # a process-wide count
    roll(same)  # one setting: 2 entries for all six
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] - graphs == 2
    torch._dynamo.reset()
    varied = [compile_policy(mock_policy(nu=0.01 * (k + 1)), backend="eager") for k in range(5)]
    with pytest.raises(torch._dynamo.exc.FailOnRecompileLimitHit):
        roll(varied)  # 5 settings x 2 entries > 8
    torch._dynamo.reset()
    with torch._dynamo.config.patch(recompile_limit=16):
        roll(varied)


@pytest.mark.parametrize("coins", list(COIN_MODES), ids=list(COIN_MODES))
@pytest.mark.parametrize("how", ["torch.compile", "compile_policy"])
def test_one_compiled_mock_policy_follows_eager_at_each_batch_shape(coins, how):
    # plain torch.compile marks the batch dimension dynamic at the second shape: the coins must trace with a
    # symbolic batch size (torch.rand(shape) did not, for the global RNG); compile_policy compiles one static graph per
    # shape; back at the first shape its graph is reused (the mock agents ignore the exploration type)
    policy = mock_policy(**({"seed": None} | COIN_MODES[coins]))
    compiled = torch.compile(policy, fullgraph=True) if how == "torch.compile" else compile_policy(policy)
    for lengths in ([3], [2, 4, 3, 5, 2, 3, 4, 5], [3, 5, 2, 4, 3, 5, 2], [3]):
        env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), policy.make_tensordict_primer()))
        ro = compare_along_rollout(policy, env, ExplorationType.DETERMINISTIC, steps=6, compiled=compiled)
        assert ro["multicalf", "use_base"].any() and not ro["multicalf", "use_base"].all()


def test_compile_policy_on_the_hopper_pair_follows_eager_across_exploration_types_and_batch_shapes():
    # one compiled policy: a new batch shape and a new exploration type compile again, a seen pair is reused; in
    # RANDOM mode the PPO alternative samples, so a graph that missed the exploration type would differ from eager
    policy = hopper_policy()
    compiled = compile_policy(policy)
    steps = [(ExplorationType.DETERMINISTIC, 1), (ExplorationType.DETERMINISTIC, 3), (ExplorationType.RANDOM, 3)]
    for mode, num_envs in [*steps, (ExplorationType.DETERMINISTIC, 1)]:
        env = hopper_env(policy, num_envs)
        ro = compare_along_rollout(policy, env, mode, 7, compiled=compiled)
        env.close()
        assert not ro["multicalf", "use_base"].all()  # the alternative acts


def test_torch_compile_on_the_hopper_pair_follows_eager():
    # a user's own torch.compile, with all of Dynamo's guards, on the shipped networks (the sampling PPO alternative)
    policy = hopper_policy()
    env = hopper_env(policy, 3)
    compare_along_rollout(policy, env, ExplorationType.RANDOM, 7)
    env.close()


COLLECTOR_CASES = {
    "global RNG": ({}, compile_settings()),
    "seed": ({"seed": 1}, compile_settings()),
    "seed, observation_and_index": ({"seed": 1, "coin_key": "observation_and_index"}, compile_settings()),
    "seed, all guards": ({"seed": 1}, {"fullgraph": True}),
}


@pytest.mark.parametrize("case", list(COLLECTOR_CASES), ids=list(COLLECTOR_CASES))
def test_a_collector_with_compile_policy_collects_what_the_eager_policy_does(case):
    # Collector(compile_policy=...) with compile_settings() or plain torch.compile settings, collectors of two batch
    # shapes with the same policy
    coins, settings = COLLECTOR_CASES[case]
    policy = mock_policy(**({"seed": None} | coins))
    for lengths in ([3, 5], [2, 4, 3]):
        env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), policy.make_tensordict_primer()))
        results = []
        for compile_policy_ in (settings, None):
            torch.manual_seed(0)
            collector = Collector(
                env,
                policy,
                frames_per_batch=12 * len(lengths),
                total_frames=24 * len(lengths),
                compile_policy=compile_policy_,
                auto_register_policy_transforms=False,
            )
            results.append(torch.cat(list(collector)))
            collector.shutdown()
        compiled, eager = results
        assert torch.equal(compiled["action"], eager["action"])
        assert torch.equal(compiled["multicalf", "use_base"], eager["multicalf", "use_base"])
        assert compiled["multicalf", "use_base"].any() and not compiled["multicalf", "use_base"].all()


@pytest.mark.parametrize("how", ["torch.compile", "compile_policy"])
def test_generator_coins_refuse_to_compile_naming_seed(how):
    policy = mock_policy(seed=None, generator=torch.Generator().manual_seed(0))
    env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
    td = env.reset()
    if how == "compile_policy":  # refused up front
        with pytest.raises(ValueError, match=r"generator=.*cannot be compiled.*seed="):
            compile_policy(policy)
    else:  # refused at the first call, with the same advice
        with pytest.raises(Exception, match=r"generator=.*cannot be compiled.*seed="):
            torch.compile(policy, fullgraph=True)(td)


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
