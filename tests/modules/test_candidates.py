"""K base candidates (MultiCALFModule.from_policies) and the comparators, against an independent loop."""

from __future__ import annotations

import math

import pytest
import torch
from torchrl.envs import Compose, InitTracker, TransformedEnv

from torchrl_multicalf import GeometricRelax, MultiCALFModule, MultiCALFTransform
from torchrl_multicalf.controllers.lqr import LQRController, lqr_gain
from torchrl_multicalf.controllers.quadratic_value import QuadraticValue
from torchrl_multicalf.envs.linear_system import LinearSystemEnv, double_integrator
from torchrl_multicalf.functional import multicalf_step
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

RELAX = GeometricRelax(p_relax=0.9, decay=0.8)


def wrap(env, policy):
    return TransformedEnv(env, Compose(InitTracker(), policy.make_tensordict_primer()))


def candidates():
    """Three bases whose values rise at different rates, and a flat alternative."""
    bases = [
        (ConstantActor([1.0]), LinearValue([0.5, 0.3], bias=0.2)),
        (ConstantActor([2.0]), LinearValue([1.0, -0.2], bias=1.0)),
        (ConstantActor([3.0]), LinearValue([0.2, 0.1], bias=0.1)),
    ]
    alt = (ConstantActor([-1.0]), LinearValue([0.2, -0.1], bias=1.0))
    return bases, alt


def reference_step(vb, va, vdb, vda, rho, u, nu, eps=1e-8):
    """One decision for one env with K candidates, in plain Python floats."""
    r_alt = (va - vda) / (abs(vda) + eps)
    best, best_margin = None, -math.inf
    for k, (v, d) in enumerate(zip(vb, vdb, strict=True)):
        if not math.isfinite(v):
            continue
        margin = (v - d) / (abs(d) + eps) - r_alt
        if margin > best_margin:
            best, best_margin = k, margin
    accept = best is not None and math.isfinite(va) and u < rho and best_margin > 0
    new_vdb = [v if math.isfinite(v) and v - d >= nu else d for v, d in zip(vb, vdb, strict=True)]
    new_vda = va if math.isfinite(va) and va - vda >= nu else vda
    return (best if accept else len(vb)), new_vdb, new_vda


class TestFunctional:
    def test_matches_reference_on_random_values(self):
        gen = torch.Generator().manual_seed(0)
        B, K = 400, 3
        vb = torch.randn(B, K, generator=gen)
        vb[::17, 1] = float("nan")
        vb[::23, 0] = float("inf")
        va = torch.randn(B, 1, generator=gen)
        va[::31] = float("nan")
        vdb, vda = torch.randn(B, K, generator=gen), torch.randn(B, 1, generator=gen)
        u = torch.rand(B, 1, generator=gen)
        actions = torch.arange(K, dtype=torch.float32).expand(B, K).unsqueeze(-1).clone()
        out = multicalf_step(
            action_base=actions,
            action_alt=torch.full((B, 1), -1.0),
            value_base=vb,
            value_alt=va,
            is_init=torch.zeros(B, 1, dtype=torch.bool),
            step=torch.full((B, 1), 2),
            base_count=torch.zeros(B, 1, dtype=torch.int64),
            v_dagger_base=vdb,
            v_dagger_alt=vda,
            value_base_init=torch.zeros(B, K),
            rho_fn=lambda t: torch.full(t.shape, 0.7),
            uniform=u,
            nu=0.1,
        )
        for i in range(B):
            choice, new_vdb, _ = reference_step(
                vb[i].tolist(), float(va[i]), vdb[i].tolist(), float(vda[i]), 0.7, float(u[i]), 0.1
            )
            assert int(out.choice[i]) == choice, i
            assert bool(out.use_base[i]) == (choice < K)
            assert float(out.action[i]) == (float(choice) if choice < K else -1.0)
            assert out.next_v_dagger_base[i].tolist() == pytest.approx(new_vdb, nan_ok=True)
        assert out.choice.shape == (B, 1) and out.choice.dtype == torch.int64
        assert bool(out.nonfinite[0]) and not bool(out.nonfinite[1])  # row 0 holds the inf

    def test_ties_go_to_the_lower_index(self):
        one = torch.ones(1, 1)
        out = multicalf_step(
            action_base=torch.tensor([[[1.0], [2.0], [3.0]]]),
            action_alt=-one,
            value_base=torch.tensor([[1.0, 3.0, 3.0]]),
            value_alt=one,
            is_init=torch.zeros(1, 1, dtype=torch.bool),
            step=torch.zeros(1, 1, dtype=torch.int64),
            base_count=torch.zeros(1, 1, dtype=torch.int64),
            v_dagger_base=torch.ones(1, 3),
            v_dagger_alt=one,
            value_base_init=torch.ones(1, 3),
            rho_fn=lambda t: torch.ones(t.shape),
            uniform=0 * one,
            nu=1e-6,
        )
        assert (int(out.choice), float(out.action)) == (1, 2.0)

    def test_monotone_guard_excludes_a_fallen_candidate(self):
        one = torch.ones(1, 1)
        kwargs = dict(
            action_base=torch.tensor([[[1.0], [2.0]]]),
            action_alt=-one,
            value_base=torch.tensor([[5.0, 3.0]]),
            value_alt=one,
            is_init=torch.zeros(1, 1, dtype=torch.bool),
            step=torch.zeros(1, 1, dtype=torch.int64),
            base_count=torch.zeros(1, 1, dtype=torch.int64),
            v_dagger_base=torch.ones(1, 2),
            v_dagger_alt=one,
            value_base_init=torch.tensor([[6.0, 2.0]]),  # candidate 0 fell below its V(S0)
            rho_fn=lambda t: torch.ones(t.shape),
            uniform=0 * one,
            nu=1e-6,
        )
        assert int(multicalf_step(**kwargs).choice) == 0
        guarded = multicalf_step(**kwargs, monotone_guard=True)
        assert (int(guarded.choice), float(guarded.rho)) == (1, 1.0)


class TestFromPolicies:
    def test_one_base_is_the_two_policy_module(self):
        bases, alt = candidates()
        a = MultiCALFModule.from_policies(bases[:1], alt, relax=RELAX, seed=3)
        b = MultiCALFModule(*bases[0], *alt, relax=RELAX, seed=3)
        ra = wrap(MockEnv([3, 5, 4]), a).rollout(12, a, break_when_any_done=False)
        rb = wrap(MockEnv([3, 5, 4]), b).rollout(12, b, break_when_any_done=False)
        assert (ra == rb).all()
        assert a.num_bases == 1 and list(a.state_dict()) == list(b.state_dict())

    def test_duplicated_candidate_changes_nothing(self):
        # the general K path against the two-policy path: a copy of the base never wins (ties go to 0)
        bases, alt = candidates()
        one = MultiCALFModule.from_policies(bases[:1], alt, relax=RELAX, seed=5)
        two = MultiCALFModule.from_policies([bases[0], bases[0]], alt, relax=RELAX, seed=5)
        r1 = wrap(MockEnv([3, 5, 4]), one).rollout(15, one, break_when_any_done=False)
        r2 = wrap(MockEnv([3, 5, 4]), two).rollout(15, two, break_when_any_done=False)
        assert r1["action"].tolist() == r2["action"].tolist()
        assert r1["multicalf", "use_base"].tolist() == r2["multicalf", "use_base"].tolist()
        assert r2["multicalf", "choice"].max() <= 2 and not (r2["multicalf", "choice"] == 1).any()
        assert (r2["multicalf", "choice"] < 2).tolist() == r2["multicalf", "use_base"].tolist()
        assert r1["next", "multicalf", "base_count"].tolist() == r2["next", "multicalf", "base_count"].tolist()
        assert r1["multicalf", "use_base"].any()

    def test_three_candidates_against_the_reference(self):
        bases, alt = candidates()
        policy = MultiCALFModule.from_policies(bases, alt, relax=RELAX, nu=0.05, seed=1)
        ro = wrap(MockEnv([4, 6]), policy).rollout(10, policy, break_when_any_done=False)
        assert ro["next", "multicalf", "v_dagger_base"].shape == (2, 10, 3)
        assert ro["multicalf", "value_base"].shape == (2, 10, 3)
        assert ro["multicalf", "action_base"].shape == (2, 10, 3, 1)
        for i in range(2):
            for n in range(10):
                td = ro[i, n]
                step = int(td["multicalf", "step"])
                vdb = (
                    td["multicalf", "value_base"].tolist()
                    if step == 0
                    else ro[i, n - 1]["next", "multicalf", "v_dagger_base"].tolist()
                )
                vda = (
                    float(td["multicalf", "value_alt"])
                    if step == 0
                    else float(ro[i, n - 1]["next", "multicalf", "v_dagger_alt"])
                )
                choice, new_vdb, _ = reference_step(
                    td["multicalf", "value_base"].tolist(),
                    float(td["multicalf", "value_alt"]),
                    vdb,
                    vda,
                    float(td["multicalf", "rho"]),
                    float(td["multicalf", "uniform"]),
                    0.05,
                )
                assert int(td["multicalf", "choice"]) == choice, (i, n)
                assert float(td["action"]) == [1.0, 2.0, 3.0, -1.0][choice]
                assert td["next", "multicalf", "v_dagger_base"].tolist() == pytest.approx(new_vdb)
        # the reference agreed at every step; both the candidates and the alternative acted
        choice = ro["multicalf", "choice"]
        counts = [int((choice == k).sum()) for k in range(4)]
        assert counts == [4, 4, 0, 12]

    def test_base_count_counts_every_candidate(self):
        bases, alt = candidates()
        policy = MultiCALFModule.from_policies(bases, alt, relax=RELAX, seed=2)
        ro = wrap(MockEnv([8]), policy).rollout(8, policy)
        choice = ro["multicalf", "choice"].flatten()
        assert ro["next", "multicalf", "base_count"].flatten().tolist() == (choice < 3).cumsum(0).tolist()

    def test_invalid_inputs(self):
        bases, alt = candidates()
        with pytest.raises(ValueError, match=r"bases must be a non-empty sequence of \(actor, value\) pairs"):
            MultiCALFModule.from_policies([], alt)
        with pytest.raises(ValueError, match=r"alternative must be one \(actor, value\) pair"):
            MultiCALFModule.from_policies(bases, alt[0])
        with pytest.raises(ValueError, match="sequences of the same length K >= 1; got 2 actors and 1 critics"):
            MultiCALFModule([bases[0][0], bases[1][0]], [bases[0][1]], *alt)
        wrong = [(ConstantActor([1.0, 1.0]), bases[0][1]), bases[1]]
        policy = MultiCALFModule.from_policies(wrong, alt)
        with pytest.raises(ValueError, match=r"the actions must have one shape; base0_actor \(ConstantActor\)"):
            wrap(MockEnv([3]), policy).rollout(2, policy)

    def test_compiled_matches_eager(self):
        bases, alt = candidates()
        policy = MultiCALFModule.from_policies(bases, alt, relax=RELAX, seed=4)
        env = wrap(MockEnv([3, 5, 4]), policy)
        eager = env.rollout(9, policy, break_when_any_done=False)
        compiled = env.rollout(9, torch.compile(policy, fullgraph=True), break_when_any_done=False)
        assert (eager == compiled).all()


class TestTransformCandidates:
    @pytest.mark.parametrize("comparator", ["relative", "same_critic"])
    def test_transform_matches_the_module(self, comparator):
        bases = [
            (ConstantActor([1.0]), q_critic([0.5, 0.3, 0.4], bias=0.2)),
            (ConstantActor([2.0]), q_critic([1.0, -0.2, -0.3], bias=1.0)),
            (ConstantActor([3.0]), q_critic([0.2, 0.1, 0.05], bias=0.1)),
        ]
        _, alt = candidates()
        kw = dict(relax=RELAX, seed=6, comparator=comparator, diagnostics=("choice", "use_base"))
        module = MultiCALFModule.from_policies(bases, alt, **kw)
        transform = MultiCALFTransform(alt[0], bases[0][1], alt[1], more_bases=bases[1:], **kw)
        ro_m = wrap(MockEnv([3, 5, 4]), module).rollout(12, module, break_when_any_done=False)
        env = TransformedEnv(MockEnv([3, 5, 4]), Compose(InitTracker(), transform))
        ro_t = env.rollout(12, bases[0][0], break_when_any_done=False)
        assert ro_t["action"].tolist() == ro_m["action"].tolist()
        assert ro_t["next", "multicalf", "choice"].tolist() == ro_m["multicalf", "choice"].tolist()
        assert (
            ro_t["next", "multicalf", "v_dagger_base"].tolist() == ro_m["next", "multicalf", "v_dagger_base"].tolist()
        )
        assert len(set(ro_m["multicalf", "choice"].flatten().tolist())) >= 2
        assert env.observation_spec["multicalf", "v_dagger_base"].shape == (3, 3)

    def test_transform_same_critic_needs_q_functions(self):
        bases, alt = candidates()
        with pytest.raises(ValueError, match=r"so more_bases\[0\] value must read the action"):
            MultiCALFTransform(
                alt[0], q_critic([0.0, 0.0, 1.0]), alt[1], more_bases=bases[1:2], comparator="same_critic"
            )


def q_critic(weights, bias=0.0):
    return LinearValue(weights, bias=bias, in_keys=["observation", "action"], out_key="state_action_value")


class TestComparators:
    def test_same_critic_compares_both_actions_on_the_base_critic(self):
        # Q_b(s, a) = 2 a: it prefers its own action +1 over the alternative's -1 at every state,
        # while the relative improvements never favour the base (its value is flat)
        base = (ConstantActor([1.0]), q_critic([0.0, 0.0, 2.0], bias=1.0))
        alt = (ConstantActor([-1.0]), LinearValue([0.3, 0.0], bias=1.0))
        relax = GeometricRelax(1.0, 0.5)
        same = MultiCALFModule(*base, *alt, relax=relax, comparator="same_critic", seed=0)
        rel = MultiCALFModule(*base, *alt, relax=relax, seed=0)
        ro_s = wrap(MockEnv([6]), same).rollout(6, same)
        ro_r = wrap(MockEnv([6]), rel).rollout(6, rel)
        assert not ro_r["multicalf", "use_base"].any()
        # same_critic: the base acts exactly where the coin falls under rho_t
        coins, rho = ro_s["multicalf", "uniform"], ro_s["multicalf", "rho"]
        assert ro_s["multicalf", "use_base"].tolist() == (coins < rho).tolist()
        assert ro_s["multicalf", "use_base"].any()

    def test_same_critic_needs_a_q_function(self):
        base = (ConstantActor([1.0]), LinearValue([0.0, 0.0]))
        with pytest.raises(ValueError, match=r"comparator=.same_critic. .* base_value must read the action .action."):
            MultiCALFModule(*base, *base, comparator="same_critic")

    def test_callable_comparator(self):
        bases, alt = candidates()

        def prefer_last(value_base, value_alt, v_dagger_base, v_dagger_alt):
            return torch.arange(value_base.shape[-1], dtype=value_base.dtype).expand_as(value_base) + 0.5

        policy = MultiCALFModule.from_policies(
            bases, alt, relax=GeometricRelax(1.0, 0.5), comparator=prefer_last, seed=0
        )
        ro = wrap(MockEnv([6]), policy).rollout(6, policy)
        choice = ro["multicalf", "choice"].flatten()
        assert set(choice.tolist()) <= {2, 3}
        assert (choice == 2).tolist() == ro["multicalf", "use_base"].flatten().tolist()

    def test_callable_margin_shape_checked(self):
        bases, alt = candidates()
        policy = MultiCALFModule.from_policies(bases, alt, comparator=lambda vb, va, db, da: vb[..., :1])
        with pytest.raises(ValueError, match=r"margin of shape \[1, 1\]; expected \[1, 3\]"):
            wrap(MockEnv([3]), policy).rollout(2, policy)

    def test_unknown_comparator(self):
        bases, alt = candidates()
        expected = r"comparator must be one of \('relative', 'paper', 'same_critic', 'calf'\)"
        with pytest.raises(ValueError, match=expected):
            MultiCALFModule(*bases[0], *alt, comparator="best")
        with pytest.raises(ValueError, match="disagree"):
            MultiCALFModule(*bases[0], *alt, comparator="relative", improvement="paper")


def prefer_base(value_base, value_alt, v_dagger_base, v_dagger_alt):
    return torch.ones_like(value_base)


COMPARATORS = ["relative", "paper", "same_critic", prefer_base]


@pytest.mark.parametrize("comparator", COMPARATORS, ids=["relative", "paper", "same_critic", "callable"])
@pytest.mark.parametrize("num_bases", [1, 3])
class TestGuarantee:
    """The guarantee does not depend on the comparator or K: rho_t bounds the non-alternative actions."""

    def make(self, comparator, num_bases, relax, alt):
        # bases that always look better: V = 10 t + 1 and Q(s, a) = 10 t + a + 1 (own action +1 > alt's -1)
        bases = [(ConstantActor([1.0 + k]), q_critic([10.0, 0.0, 1.0], bias=1.0)) for k in range(num_bases)]
        # drawn coins: counter coins keyed by V(S_0) would repeat across the identical MockEnv episodes
        gen = torch.Generator().manual_seed(11)
        return MultiCALFModule.from_policies(bases, alt, relax=relax, nu=1e-6, comparator=comparator, generator=gen)

    def test_base_count_below_total(self, comparator, num_bases):
        relax = GeometricRelax(0.8, 0.9)
        policy = self.make(comparator, num_bases, relax, (ConstantActor([-1.0]), LinearValue([0.0, 0.0], bias=1.0)))
        n_envs = 2000
        ro = wrap(MockEnv([60] * n_envs), policy).rollout(60, policy)
        counts = ro["next", "multicalf", "base_count"][:, -1].double()
        assert counts.mean() > 0.5 * relax.total()  # the bases do act
        assert counts.mean() <= relax.total() + 5 * counts.std() / math.sqrt(n_envs)

    def test_linear_system_goal_rate_is_the_alternatives(self, comparator, num_bases):
        A, B = double_integrator(0.1)
        K, P = lqr_gain(A, B, R=torch.eye(1, dtype=torch.float64) * 0.1)
        lqr = (LQRController(K), QuadraticValue(P.float()))
        env = LinearSystemEnv(batch_size=[200], w_max=0.002, goal_radius=0.1)
        policy = self.make(comparator, num_bases, GeometricRelax(0.8, 0.9), lqr)
        env = wrap(env, policy)
        env.set_seed(0)
        ro = env.rollout(150, policy)
        alone = LinearSystemEnv(batch_size=[200], w_max=0.002, goal_radius=0.1)
        alone.set_seed(0)
        ro_alt = alone.rollout(150, lqr[0])
        reached = (ro["next", "goal_distance"][:, -1] == 0).double().mean()
        reached_alt = (ro_alt["next", "goal_distance"][:, -1] == 0).double().mean()
        assert reached_alt == 1.0 and reached == reached_alt
        assert ro["next", "multicalf", "base_count"][:, -1].double().mean() > 0  # the bases pushed it away


class TestCandidatesInCollectors:
    def test_batched_env_collector_with_resets(self):
        from torchrl.collectors import Collector
        from torchrl.envs import SerialEnv

        bases, alt = candidates()
        # every MockEnv episode starts at [0, 0]: the batch index separates their coins
        policy = MultiCALFModule.from_policies(bases, alt, relax=RELAX, seed=8, coin_key="observation_and_index")
        env = SerialEnv(3, [lambda: MockEnv([3]), lambda: MockEnv([5]), lambda: MockEnv([4])])
        env = TransformedEnv(env, Compose(InitTracker(), policy.make_tensordict_primer()))
        collector = Collector(env, policy, frames_per_batch=24, total_frames=72, auto_register_policy_transforms=False)
        choices = set()
        for data in collector:
            choice = data["multicalf", "choice"].squeeze(-1)
            is_init = data["is_init"].squeeze(-1)
            assert (data["multicalf", "step"].squeeze(-1)[is_init] == 0).all()
            assert data["multicalf", "v_dagger_base"].shape == (*data.batch_size, 3)
            # base_count counts the steps any candidate acted, since the episode's start
            count = data["next", "multicalf", "base_count"].squeeze(-1)
            prev = torch.where(is_init, 0, data["multicalf", "base_count"].squeeze(-1))
            assert (count == prev + (choice < 3)).all()
            expected = torch.tensor([1.0, 2.0, 3.0, -1.0])[choice]
            assert torch.equal(data["action"].squeeze(-1), expected)
            choices |= set(choice.flatten().tolist())
        collector.shutdown()
        assert 3 in choices and len(choices) >= 2


def test_rule_options_readable_on_the_module():
    bases, alt = candidates()
    policy = MultiCALFModule.from_policies(bases, alt, relax=RELAX, nu=0.2, improvement="paper", monotone_guard=True)
    assert (policy.relax, policy.nu, policy.improvement, policy.monotone_guard) == (RELAX, 0.2, "paper", True)
    assert policy.num_bases == 3
