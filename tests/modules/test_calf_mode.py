"""The CALF wrapper's rule as a mode of the one rule (comparator="calf", acceptance, value_clip, the goal lock),
against a hand-written loop of the published rule."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from torchrl.data import Binary
from torchrl.envs import Compose, InitTracker, Transform, TransformedEnv

from torchrl_multicalf import GeometricRelax, MultiCALFModule, MultiCALFTransform, compile_policy, export_policy
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.modules.rule import MultiCALFRule
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

F32 = np.float32


class GoalAfter(Transform):
    """``in_goal`` is set from step ``k`` of each MockEnv episode on (its observation's first entry is the step)."""

    def __init__(self, k: int) -> None:
        super().__init__(in_keys=["observation"], out_keys=["in_goal"])
        self.k = k

    def _call(self, next_tensordict):
        return next_tensordict.set("in_goal", next_tensordict["observation"][..., :1] >= self.k)

    def _reset(self, tensordict, tensordict_reset):
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec):
        observation_spec["in_goal"] = Binary(n=1, shape=(*observation_spec.shape, 1), dtype=torch.bool)
        return observation_spec


def reference(values, coins, in_goal, is_init, *, nu, p, lam, clip, acceptance):
    """The CALF wrapper for one env: v† := V_b(S_0); accept on V_b - v† >= nu or on U < p lam^t; v† := V_b where the
    critic condition holds outside the goal set (inside it the fallback acts and v† stays)."""
    v_dagger, t, decisions, daggers = F32(0.0), 0, [], []
    for v, u, goal, init in zip(values, coins, in_goal, is_init, strict=True):
        v = min(F32(v), F32(clip))
        if init:
            v_dagger, t = v, 0
        wins = bool(F32(v - v_dagger) >= F32(nu))
        coin = float(F32(u)) < p * lam**t
        accepted = (wins or coin) if acceptance == "or" else (wins and coin)
        decisions.append(accepted and not goal)
        if wins and not goal:
            v_dagger = v
        daggers.append(float(v_dagger))
        t += 1
    return decisions, daggers


@pytest.mark.parametrize("acceptance", ["or", "and"])
@pytest.mark.parametrize("goal_lock", [False, True])
def test_calf_mode_matches_the_hand_written_rule(acceptance, goal_lock):
    g = torch.Generator().manual_seed(1)
    n, steps, nu, p, lam, clip = 16, 40, 0.05, 1.0, 0.9, 0.0
    values = -torch.rand(steps, n, 1, generator=g) * 2 + torch.linspace(0, 1.5, steps).reshape(steps, 1, 1)
    coins = torch.rand(steps, n, 1, generator=g)
    in_goal = torch.rand(steps, n, 1, generator=g) < 0.2
    is_init = torch.zeros(steps, n, 1, dtype=torch.bool)
    is_init[0] = True
    is_init[17, ::3] = True  # some envs restart mid-way
    options = MultiCALFOptions(
        relax=GeometricRelax(p, lam), nu=nu, comparator="calf", acceptance=acceptance, value_clip=clip
    )
    rule = MultiCALFRule(options)
    state = rule.zero_state(torch.Size([n]))
    got, got_dagger = [], []
    for t in range(steps):
        _, diag, state = rule(
            torch.ones(n, 1),
            -torch.ones(n, 1),
            values[t],
            torch.full((n, 1), float("nan")),
            is_init[t],
            state,
            uniform=coins[t],
            in_goal=in_goal[t] if goal_lock else None,
        )
        got.append(diag["use_base"])
        got_dagger.append(state["v_dagger_base"])
    got, got_dagger = torch.stack(got), torch.stack(got_dagger)
    for e in range(n):
        expected, daggers = reference(
            values[:, e, 0].tolist(),
            coins[:, e, 0].tolist(),
            in_goal[:, e, 0].tolist() if goal_lock else [False] * steps,
            is_init[:, e, 0].tolist(),
            nu=nu,
            p=p,
            lam=lam,
            clip=clip,
            acceptance=acceptance,
        )
        assert got[:, e, 0].tolist() == expected, e
        assert got_dagger[:, e, 0].tolist() == pytest.approx(daggers, abs=0), e
    assert got.any() and not got.all()  # the rule decided both ways (the alternative's NaN value did not block it)


def test_calf_wrapper_options_and_refusals():
    options = MultiCALFOptions.calf_wrapper(nu=0.050876, relax=GeometricRelax(1.0, 0.99), seed=0)
    assert (options.comparator, options.acceptance, options.value_clip) == ("calf", "or", 0.0)
    with pytest.raises(ValueError, match="acceptance='or' .* needs the CALF comparison and an upper bound"):
        MultiCALFOptions(acceptance="or")
    with pytest.raises(ValueError, match="acceptance='or' .* got comparator='calf', value_clip=None"):
        MultiCALFOptions(comparator="calf", acceptance="or")
    with pytest.raises(ValueError, match="acceptance must be one of"):
        MultiCALFOptions(acceptance="xor")


def calf_policy(**kw):
    options = MultiCALFOptions.calf_wrapper(nu=0.3, relax=GeometricRelax(1.0, 0.7), seed=5)
    # base value t - 3 (clipped at 0), improving by 1 per step; the alternative's value is not read
    return MultiCALFModule(
        ConstantActor([1.0]),
        LinearValue([1.0, 0.0], bias=-3.0),
        ConstantActor([-1.0]),
        LinearValue([0.0, 0.0]),
        options=options,
        **kw,
    )


def test_goal_lock_in_the_module():
    policy = calf_policy(goal_key="in_goal")
    env = TransformedEnv(MockEnv([6, 6]), Compose(InitTracker(), policy.make_tensordict_primer()))
    td = env.reset()
    with pytest.raises(
        ValueError, match="goal_key=.*'in_goal'.* must hold a bool \\[\\*batch, 1\\] flag.*found nothing"
    ):
        policy(td.clone())
    td["in_goal"] = torch.tensor([[True], [False]])
    td = env.rand_step(td)
    td["in_goal"] = torch.tensor([[True], [False]])
    out = policy(td.clone())
    # env 1 improves by 1 >= nu: accepted on the critic alone; env 0 is in the goal set: the alternative acts
    assert out["multicalf", "use_base"].flatten().tolist() == [False, True]


def test_calf_module_compiled_and_exported_agree(tmp_path, eager_random_numbers):
    policy = calf_policy()
    env = TransformedEnv(MockEnv([5, 9, 7]), Compose(InitTracker(), policy.make_tensordict_primer()))
    ro = env.rollout(16, policy, break_when_any_done=False)
    use = ro["multicalf", "use_base"]
    assert use.any() and not use.all()
    env_c = TransformedEnv(MockEnv([5, 9, 7]), Compose(InitTracker(), policy.make_tensordict_primer()))
    assert torch.equal(
        env_c.rollout(16, compile_policy(policy), break_when_any_done=False)["multicalf", "use_base"], use
    )
    step = torch.export.load(export_policy(policy, ro["observation"][:, 0], tmp_path / "calf.pt2")).module()
    state = [policy.rule.zero_state(torch.Size([3])).get(n) for n in policy.rule.state_keys]
    for t in range(16):
        action, use_base, *state = step(
            ro["observation"][:, t], ro["is_init"][:, t], ro["multicalf", "uniform"][:, t], *state
        )
        assert use_base.tolist() == use[:, t].tolist(), t
        assert action.tolist() == ro["action"][:, t].tolist(), t


def test_goal_locked_calf_module_compiled_and_exported_agree(tmp_path, eager_random_numbers):
    policy = calf_policy(goal_key="in_goal")
    goal = GoalAfter(4)  # the flag is set from step 4 of each episode on
    env = TransformedEnv(MockEnv([5, 9, 7]), Compose(InitTracker(), goal, policy.make_tensordict_primer()))
    ro = env.rollout(16, policy, break_when_any_done=False)
    use, in_goal = ro["multicalf", "use_base"], ro["in_goal"]
    assert in_goal.any() and not in_goal.all()
    assert not use[in_goal].any() and use[~in_goal].any()  # the lock holds, and the base still acts outside it
    env_c = TransformedEnv(MockEnv([5, 9, 7]), Compose(InitTracker(), GoalAfter(4), policy.make_tensordict_primer()))
    assert torch.equal(
        env_c.rollout(16, compile_policy(policy), break_when_any_done=False)["multicalf", "use_base"], use
    )
    step = torch.export.load(export_policy(policy, ro["observation"][:, 0], tmp_path / "goal.pt2")).module()
    state = [policy.rule.zero_state(torch.Size([3])).get(n) for n in policy.rule.state_keys]
    for t in range(16):
        action, use_base, *state = step(
            ro["observation"][:, t], ro["is_init"][:, t], ro["multicalf", "uniform"][:, t], in_goal[:, t], *state
        )
        assert use_base.tolist() == use[:, t].tolist(), t
        assert action.tolist() == ro["action"][:, t].tolist(), t


def test_goal_locked_calf_transform_matches_the_module(eager_random_numbers):
    module = calf_policy(goal_key="in_goal")
    ro = TransformedEnv(MockEnv([5, 9, 7]), Compose(InitTracker(), GoalAfter(4), module.make_tensordict_primer()))
    ro = ro.rollout(16, module, break_when_any_done=False)
    transform = MultiCALFTransform(
        module.alt_actor, module.base_value, module.alt_value, options=module.rule.options, goal_key="in_goal"
    )
    env = TransformedEnv(MockEnv([5, 9, 7]), Compose(InitTracker(), GoalAfter(4), transform))
    got = env.rollout(16, module.base_actor, break_when_any_done=False)
    use = got["next", "multicalf", "use_base"]
    assert torch.equal(use, ro["multicalf", "use_base"])
    assert torch.equal(got["action"], ro["action"])
    assert not use[got["in_goal"]].any()
    with pytest.raises(ValueError, match="MultiCALFTransform: goal_key=.*'missing'.* found nothing"):
        bad = MultiCALFTransform(
            module.alt_actor, module.base_value, module.alt_value, options=module.rule.options, goal_key="missing"
        )
        TransformedEnv(MockEnv([5, 9, 7]), Compose(InitTracker(), bad)).rollout(2, module.base_actor)


def test_goal_lock_keeps_v_dagger_as_published():
    # the sequence: V = -10, -8, -5, -2 inside the goal set, then -6, -5.5 outside it. The published rule
    # keeps v† = -10 inside (no update there), so both later steps improve on it by >= nu and the base acts; an
    # update inside the goal set would end at v† = -2 and the base would never act again
    options = MultiCALFOptions.calf_wrapper(nu=0.1, relax=GeometricRelax(0.0, 0.0), value_clip=0.0)
    rule = MultiCALFRule(options, diagnostics=("use_base",))
    state = rule.zero_state(torch.Size([1]))
    values = [-10.0, -8.0, -5.0, -2.0, -6.0, -5.5]
    goal = [True, True, True, True, False, False]
    decisions, daggers = [], []
    for t, (v, g) in enumerate(zip(values, goal, strict=True)):
        _, diag, state = rule(
            torch.ones(1, 1),
            torch.zeros(1, 1),
            torch.tensor([[v]]),
            torch.zeros(1, 1),
            torch.tensor([[t == 0]]),
            state,
            uniform=torch.ones(1, 1),
            in_goal=torch.tensor([[g]]),
        )
        decisions.append(bool(diag["use_base"]))
        daggers.append(float(state["v_dagger_base"]))
    assert decisions == [False, False, False, False, True, True]
    assert daggers == [-10.0, -10.0, -10.0, -10.0, -6.0, -5.5]
