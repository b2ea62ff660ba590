"""Shapes and keys a user can get wrong: each gets an error naming the module, never a silent result."""

from __future__ import annotations

import contextlib
import functools

import pytest
import torch
from tensordict.nn import TensorDictModule
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_multicalf import MultiCALFModule, MultiCALFTransform
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

LENGTHS = [3, 5, 4]


class _Squeezed(torch.nn.Module):
    def forward(self, observation):
        return observation[..., 0]  # [B]: the trailing 1 squeezed away


class _Wide(torch.nn.Module):
    def forward(self, observation):
        return observation[..., :2]  # [B, 2]: one value per feature, not per env


def squeezed_value():
    return TensorDictModule(_Squeezed(), in_keys=["observation"], out_keys=["state_value"])


def wide_value():
    return TensorDictModule(_Wide(), in_keys=["observation"], out_keys=["state_value"])


def rollout_module(base_value, alt_value=None, base_actor=None):
    policy = MultiCALFModule(
        base_actor or ConstantActor([1.0]),
        base_value,
        ConstantActor([-1.0]),
        alt_value or LinearValue([1.0, 0.0]),
    )
    env = TransformedEnv(MockEnv(LENGTHS), Compose(InitTracker(), policy.make_tensordict_primer()))
    return env.rollout(3, policy)


@pytest.mark.parametrize(
    ("make", "shape"),
    [(squeezed_value, r"\[3\]"), (wide_value, r"\[3, 2\]")],
)
def test_module_refuses_value_shapes(make, shape):
    with pytest.raises(
        ValueError,
        match=rf"MultiCALFModule: base_value \(TensorDictModule, key 'state_value'\) gave a value of shape {shape}; "
        r"expected \[3, 1\]",
    ):
        rollout_module(make())


def test_module_refuses_alt_value_shape():
    with pytest.raises(
        ValueError, match=r"alt_value \(TensorDictModule, key 'state_value'\) gave a value of shape \[3\]"
    ):
        rollout_module(LinearValue([1.0, 0.0]), alt_value=squeezed_value())


def test_module_names_the_missing_action_key():
    actor = ConstantActor([1.0], out_key="act")
    with pytest.raises(KeyError, match=r"base_actor \(ConstantActor\) did not write the action key 'action'"):
        rollout_module(LinearValue([1.0, 0.0]), base_actor=actor)


def make_transform(base_value=None, alt_value=None, **kw):
    return MultiCALFTransform(
        ConstantActor([-1.0]),
        base_value or LinearValue([0.5, 0.3, 0.0], in_keys=["observation", "action"]),
        alt_value or LinearValue([0.2, -0.1]),
        **kw,
    )


def test_transform_refuses_value_shapes():
    env = TransformedEnv(MockEnv(LENGTHS), Compose(InitTracker(), make_transform(alt_value=squeezed_value())))
    with pytest.raises(ValueError, match=r"MultiCALFTransform: alt_value \(TensorDictModule, key 'state_value'\) gave"):
        env.rollout(3, ConstantActor([1.0]))


def test_transform_refuses_action_shape():
    env = TransformedEnv(
        MockEnv(LENGTHS, action_dim=2),
        Compose(
            InitTracker(),
            make_transform(base_value=LinearValue([0.5, 0.3, 0.0, 0.0], in_keys=["observation", "action"])),
        ),
    )
    with pytest.raises(
        ValueError, match=r"the policy \(base proposal\) gave \[3, 2\] and alt_actor \(ConstantActor\) gave \[3, 1\]"
    ):
        env.rollout(3, ConstantActor([1.0, 1.0]))


def test_transform_inside_parallel_env_workers_raises(capfd):
    """The worker stops with the fix in its message (TorchRL reports the dead worker in the caller)."""
    from torchrl.envs import ParallelEnv

    def make():
        return TransformedEnv(MockEnv(4), Compose(InitTracker(), make_transform(seed=0)))

    env = ParallelEnv(2, make)
    try:
        with pytest.raises(RuntimeError):
            env.rollout(3, ConstantActor([1.0]))
    finally:
        with contextlib.suppress(RuntimeError):  # closing reports the dead worker again
            env.close()
    err = capfd.readouterr().err
    assert "MultiCALFTransform received the action in shared memory" in err
    assert "TransformedEnv(ParallelEnv(n, make_env), Compose(InitTracker(), MultiCALFTransform(...)))" in err


def test_generator_pickles_with_its_state():
    import pickle

    policy = _seeded_policy(generator=torch.Generator().manual_seed(0))
    copy = pickle.loads(pickle.dumps(policy))
    assert torch.equal(copy.rule.generator.get_state(), policy.rule.generator.get_state())
    assert (
        torch.rand(3, generator=copy.rule.generator).tolist() == torch.rand(3, generator=policy.rule.generator).tolist()
    )


def test_seed_and_generator_together_refused():
    with pytest.raises(ValueError, match="give seed .* or generator .*, not both"):
        make_transform(seed=1, generator=torch.Generator())


def _mock_env_with_primer(length, policy):
    return TransformedEnv(MockEnv(length), Compose(InitTracker(), policy.make_tensordict_primer()))


def _seeded_policy(**kw):
    return MultiCALFModule(
        ConstantActor([1.0]), LinearValue([1.0, 0.0]), ConstantActor([-1.0]), LinearValue([0.0, 0.0]), **kw
    )


def test_seeded_coins_same_decisions_in_multiprocess_collector():
    from torchrl.collectors import MultiSyncCollector

    policy = _seeded_policy(seed=7)
    lengths = [3, 5]
    collector = MultiSyncCollector(
        [functools.partial(_mock_env_with_primer, n, policy) for n in lengths],
        policy,
        frames_per_batch=20,
        total_frames=20,
        auto_register_policy_transforms=False,
    )
    batch = next(iter(collector))
    collector.shutdown()
    for i, n in enumerate(lengths):
        ref = _mock_env_with_primer(n, policy).rollout(10, policy, break_when_any_done=False)
        worker = batch[i]
        assert torch.equal(worker["multicalf", "uniform"], ref["multicalf", "uniform"]), i
        assert torch.equal(worker["multicalf", "use_base"], ref["multicalf", "use_base"]), i
    assert batch["multicalf", "use_base"].any()


def test_generator_runs_in_multiprocess_collector():
    """It used to crash the spawned workers ("unable to resize file"); each worker now gets a copy."""
    from torchrl.collectors import MultiSyncCollector

    policy = _seeded_policy(generator=torch.Generator().manual_seed(0))
    collector = MultiSyncCollector(
        [functools.partial(_mock_env_with_primer, n, policy) for n in (3, 5)],
        policy,
        frames_per_batch=20,
        total_frames=20,
        auto_register_policy_transforms=False,
    )
    batch = next(iter(collector))
    collector.shutdown()
    # each worker runs exactly as one process does with a copy of the seed-0 generator one draw ahead: the
    # worker's SyncDataCollector calls the policy once on a fake input to find its output keys
    for i, n in enumerate((3, 5)):
        ref_policy = _seeded_policy(generator=torch.Generator().manual_seed(0))
        torch.rand((), generator=ref_policy.rule.generator)
        ref = _mock_env_with_primer(n, ref_policy).rollout(10, ref_policy, break_when_any_done=False)
        worker = batch[i]
        for key in ref.keys(True, True):
            assert torch.equal(worker[key], ref[key]), (i, key)
    stream = torch.rand(11, generator=torch.Generator().manual_seed(0))[1:]
    assert batch["multicalf", "uniform"].squeeze(-1).tolist() == [stream.tolist()] * 2  # the same coins in both
