"""commit=k: an accepted base action keeps the base acting for k - 1 more steps; Theorem 1's finiteness still holds."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_multicalf import GeometricRelax, MultiCALFModule, MultiCALFTransform, compile_policy, export_policy
from torchrl_multicalf.functional import multicalf_step
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

K = 4
RELAX = GeometricRelax(p_relax=0.5, decay=0.9)  # total() = 5


def policy(commit=K, **kw):
    # the base's value grows with t, the alternative's is flat: the base wins every comparison, the coin decides
    return MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([1.0, 0.0]),
        ConstantActor([-1.0]),
        LinearValue([0.0, 0.0]),
        relax=RELAX,
        seed=kw.pop("seed", 0),
        coin_key=kw.pop("coin_key", "observation_and_index"),  # MockEnv's episodes all start at [0, 0]
        commit=commit,
        **kw,
    )


def rollout(module, lengths, steps):
    env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), module.make_tensordict_primer()))
    return env.rollout(steps, module, break_when_any_done=False)


def runs(flags):
    """Lengths of the maximal runs of True in a list."""
    out, n = [], 0
    for f in [*flags, False]:
        if f:
            n += 1
        elif n:
            out.append(n)
            n = 0
    return out


def test_base_actions_come_in_blocks_of_k_and_are_finitely_many():
    lengths = [60] * 64
    ro = rollout(policy(), lengths, 60)
    use = ro["multicalf", "use_base"].squeeze(-1)
    blocks = [r for row in use.tolist() for r in runs(row)]
    assert blocks and all(r % K == 0 for r in blocks)  # a block ends after k steps and may be followed by another
    assert max(blocks) > K  # some acceptances right after a commitment ended
    # Theorem 1: the acceptances are the coin's, sum rho_t < inf; each brings k base actions at most
    base_count = ro["next", "multicalf", "base_count"][:, -1].squeeze(-1).float()
    assert float(base_count.mean()) <= K * RELAX.total()
    assert torch.equal(base_count, use.sum(-1).float())  # every committed step counts as a base action
    assert not use[:, RELAX.horizon(1e-6) + K :].any()  # none once rho_t is negligible and the last block ended


def test_commit_one_keeps_the_papers_rule_and_state():
    module = MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([1.0, 0.0]),
        ConstantActor([-1.0]),
        LinearValue([0.0, 0.0]),
        relax=RELAX,
        seed=0,
        coin_key="observation_and_index",
    )
    ro1, ro = rollout(policy(commit=1), [7, 9], 12), rollout(module, [7, 9], 12)
    assert torch.equal(ro1["multicalf", "use_base"], ro["multicalf", "use_base"])
    assert "commit_left" not in ro1["next", "multicalf"].keys()


def test_a_nonfinite_value_ends_the_commitment():
    one = torch.ones(2, 1)
    kw = dict(
        action_base=one,
        action_alt=-one,
        value_alt=one,
        is_init=torch.zeros(2, 1, dtype=torch.bool),
        step=torch.full((2, 1), 3),
        base_count=torch.full((2, 1), 2),
        v_dagger_base=one,
        v_dagger_alt=one,
        value_base_init=one,
        rho_fn=lambda t: 0.0 * t.double(),
        uniform=0.5 * one,
        nu=0.01,
        commit=K,
        commit_left=torch.full((2, 1), 2),
        commit_choice=torch.zeros(2, 1, dtype=torch.int64),
    )
    out = multicalf_step(value_base=torch.tensor([[0.5], [math.nan]]), **kw)
    # env 0: committed (no coin needed: rho is 0), one step fewer to go; env 1: NaN, the alternative acts
    assert out.use_base.flatten().tolist() == [True, False]
    assert out.next_commit_left.flatten().tolist() == [1, 0]
    assert out.next_base_count.flatten().tolist() == [3, 2]


def test_commit_is_refused_when_not_a_positive_int():
    for bad in (0, 2.0, True):
        with pytest.raises(ValueError, match="commit must be an int >= 1"):
            policy(commit=bad)


def test_module_transform_compiled_and_exported_agree(tmp_path, eager_random_numbers):
    lengths, steps = [9, 13, 11], 20
    module = policy()
    ro = rollout(module, lengths, steps)
    use = ro["multicalf", "use_base"]
    assert use.any() and not use.all()
    # the transform: the same rule on the env side (the base actor is the collector's policy)
    guard = MultiCALFTransform(
        ConstantActor([-1.0]),
        LinearValue([1.0, 0.0, 0.0], in_keys=["observation", "action"]),
        LinearValue([0.0, 0.0]),
        options=module.options,
    )
    env = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), guard))
    ro_t = env.rollout(steps, ConstantActor([1.0]), break_when_any_done=False)
    assert torch.equal(ro_t["next", "multicalf", "use_base"], use)
    assert torch.equal(ro_t["next", "multicalf", "commit_left"], ro["next", "multicalf", "commit_left"])
    # compiled
    compiled = compile_policy(module)
    env_c = TransformedEnv(MockEnv(lengths), Compose(InitTracker(), module.make_tensordict_primer()))
    ro_c = env_c.rollout(steps, compiled, break_when_any_done=False)
    assert torch.equal(ro_c["multicalf", "use_base"], use)
    # exported: the state travels as inputs, commit_left and commit_choice after the six others
    step = torch.export.load(export_policy(module, ro["observation"][:, 0], tmp_path / "commit.pt2")).module()
    state = [module.rule.zero_state(torch.Size([3])).get(n) for n in module.rule.state_keys]
    assert len(state) == 8
    for t in range(steps):
        action, use_base, *state = step(
            ro["observation"][:, t], ro["is_init"][:, t], ro["multicalf", "uniform"][:, t], *state
        )
        assert use_base.tolist() == use[:, t].tolist(), t
        assert action.tolist() == ro["action"][:, t].tolist(), t
        assert state[-2].tolist() == ro["next", "multicalf", "commit_left"][:, t].tolist(), t
