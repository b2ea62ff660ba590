"""Hand-derived tables for the pure switching rule."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_multicalf.functional import multicalf_select, multicalf_step, safe_reference

NAN, INF = float("nan"), float("inf")


def col(*xs):
    return torch.tensor(xs, dtype=torch.float32).unsqueeze(-1)


def select(vb, va, db, da, rho=1.0, u=0.0, **kw):
    n = len(vb)
    use, nb, na = multicalf_select(
        col(*vb),
        col(*va),
        col(*db),
        col(*da),
        col(*[rho] * n),
        col(*[u] * n),
        nu=kw.pop("nu", 0.01),
        **kw,
    )
    return use.flatten().tolist(), nb.flatten().tolist(), na.flatten().tolist()


class TestMulticalfSelect:
    def test_table_relative(self):
        # rows: (V_b, V_a, v†_b, v†_a) -> r_b, r_a by hand
        #   (2, 1, 1, 1): r_b = 1/1 = 1, r_a = 0           -> base
        #   (1, 2, 1, 1): r_b = 0, r_a = 1                 -> alt
        #   (3, 6, 2, 4): r_b = 0.5, r_a = 0.5 (tie)       -> alt (strict >)
        #   (4, 1, 2, 1): r_b = 1, r_a = 0                 -> base
        use, nb, na = select([2, 1, 3, 4], [1, 2, 6, 1], [1, 1, 2, 2], [1, 1, 4, 1])
        assert use == [True, False, False, True]
        assert nb == [2.0, 1.0, 3.0, 4.0]
        assert na == [1.0, 2.0, 6.0, 1.0]

    def test_coin_gates_the_base(self):
        use, _, _ = select([2, 2, 2], [1, 1, 1], [1, 1, 1], [1, 1, 1], rho=0.5, u=0.0)
        assert use == [True, True, True]
        use, _, _ = select([2], [1], [1], [1], rho=0.5, u=0.5)
        assert use == [False]  # U < rho is strict
        use, _, _ = select([2], [1], [1], [1], rho=0.0, u=0.0)
        assert use == [False]

    def test_negative_reference_value(self):
        # Pendulum-like: all values negative. Base improves from -10 to -5 (r_b = 5/10 = 0.5),
        # alternative from -10 to -9 (r_a = 0.1). "relative" picks the base; "paper" divides by
        # the negative v† and flips the comparison (r_b = -0.5 < r_a = -0.1).
        assert select([-5], [-9], [-10], [-10])[0] == [True]
        assert select([-5], [-9], [-10], [-10], improvement="paper")[0] == [False]

    def test_zero_reference_value(self):
        # v† = 0: "relative" uses |v†| + eps, so an improvement of 1 beats 0.5.
        assert select([1.0], [0.5], [0.0], [0.0])[0] == [True]
        # "paper" gives inf vs inf: not strictly greater -> alternative
        assert select([1.0], [0.5], [0.0], [0.0], improvement="paper")[0] == [False]

    def test_paper_mode_matches_printed_ratio(self):
        use, _, _ = select([3.0], [5.0], [2.0], [4.0], improvement="paper")
        assert use == [True]  # 1/2 > 1/4

    @pytest.mark.parametrize("bad", [NAN, INF, -INF])
    def test_nan_critic_falls_back(self, bad):
        use, nb, na = select([bad, 2.0], [1.0, bad], [1.0, 1.0], [1.0, 1.0])
        assert use == [False, False]
        assert nb == [1.0, 2.0]  # a non-finite value never becomes v†
        assert na == [1.0, 1.0]

    def test_nu_boundaries(self):
        # d == nu updates (>=), d just below does not, negative d never does.
        _, nb, na = select([1.5, 1.49, 0.5], [2.0, 1.0, 1.0], [1.0, 1.0, 1.0], [1.5, 1.5, 1.5], nu=0.5)
        assert nb == [1.5, 1.0, 1.0]
        assert na == [2.0, 1.5, 1.5]

    def test_nu_zero_is_refused(self):
        # Theorem 1's argument needs nu > 0 (each update of v† raises it by at least nu)
        with pytest.raises(ValueError, match=r"nu must be a finite float > 0 .*Theorem 1 needs nu > 0\); got 0.0"):
            select([1.0], [1.0], [1.0], [1.0], nu=0.0)

    def test_no_broadcasting(self):
        # a [3] value against [3, 1] ones would return [3, 3]: every env compared with every other
        one = torch.ones(3, 1)
        with pytest.raises(ValueError, match=r"value_alt has shape \[3, 1\]; expected \[3\]"):
            multicalf_select(torch.full((3,), 2.0), one, one, one, rho=one, uniform=0 * one, nu=0.1)
        with pytest.raises(ValueError, match=r"uniform has shape \[1\]; expected \[3, 1\]"):
            multicalf_select(2 * one, one, one, one, rho=one, uniform=torch.zeros(1), nu=0.1)

    @pytest.mark.parametrize("nu", [-0.1, 0.0, NAN, INF, "0.1", True])
    def test_invalid_nu(self, nu):
        with pytest.raises(ValueError, match="nu must be a finite float > 0"):
            select([1.0], [1.0], [1.0], [1.0], nu=nu)

    def test_invalid_improvement(self):
        with pytest.raises(ValueError, match="improvement must be one of"):
            select([1.0], [1.0], [1.0], [1.0], improvement="ratio")


class TestSafeReference:
    def test_values(self):
        assert safe_reference(torch.tensor([1.0, NAN, -INF, INF])).tolist() == [
            1.0,
            -INF,
            -INF,
            -INF,
        ]

    def test_first_finite_value_replaces_it(self):
        _, nb, _ = select([3.0], [0.0], [-INF], [0.0])
        assert nb == [3.0]


class TestMulticalfStep:
    def _step(self, **kw):
        one = torch.ones(2, 1)
        args = dict(
            action_base=torch.ones(2, 1),
            action_alt=-torch.ones(2, 1),
            value_base=torch.tensor([[2.0], [2.0]]),
            value_alt=one,
            is_init=torch.tensor([[False], [False]]),
            step=torch.tensor([[3], [0]]),
            base_count=torch.tensor([[1], [0]]),
            v_dagger_base=one,
            v_dagger_alt=one,
            value_base_init=one,
            rho_fn=lambda t: 0.5 ** t.float(),
            uniform=torch.full((2, 1), 0.2),
            nu=0.01,
        )
        args.update(kw)
        return multicalf_step(**args)

    def test_rho_uses_each_envs_own_step(self):
        out = self._step()
        assert out.rho.flatten().tolist() == [0.125, 1.0]
        assert out.use_base.flatten().tolist() == [False, True]  # 0.2 < 0.125 is False
        assert out.next_step.flatten().tolist() == [4, 1]
        assert out.next_base_count.flatten().tolist() == [1, 1]

    def test_is_init_restarts_episode(self):
        out = self._step(is_init=torch.tensor([[True], [False]]))
        # env 0: step 0, v† := V(S0) = (2, 1): no improvement, alternative; counters restart
        assert out.use_base.flatten().tolist() == [False, True]
        assert out.next_step.flatten().tolist() == [1, 1]
        assert out.next_base_count.flatten().tolist() == [0, 1]
        assert out.next_v_dagger_base.flatten().tolist() == [2.0, 2.0]
        assert out.value_base_init.flatten().tolist() == [2.0, 1.0]

    def test_monotone_guard(self):
        # both envs at step 0 (rho = 1 > U = 0.2) with r_b = 1 > r_a = 0: the base acts in both unless
        # the guard zeroes rho where V_b = 2 < V_b(S0), i.e. in env 0 (V_b(S0) = 3), not env 1 (1)
        kw = dict(value_base_init=torch.tensor([[3.0], [1.0]]), step=torch.tensor([[0], [0]]))
        control = self._step(**kw)
        assert control.rho.flatten().tolist() == [1.0, 1.0]
        assert control.use_base.flatten().tolist() == [True, True]
        out = self._step(monotone_guard=True, **kw)
        assert out.rho.flatten().tolist() == [0.0, 1.0]
        assert out.use_base.flatten().tolist() == [False, True]
        assert out.next_base_count.flatten().tolist() == [1, 1]  # env 0 keeps its count, env 1 adds one

    def test_monotone_guard_at_equal_value(self):
        # the guard is strict: V_b == V_b(S0) keeps rho
        out = self._step(monotone_guard=True, step=torch.tensor([[0], [0]]), value_base_init=torch.full((2, 1), 2.0))
        assert out.rho.flatten().tolist() == [1.0, 1.0]

    def test_refuses_broadcasting(self):
        with pytest.raises(ValueError, match=r"value_alt has shape \[2\]; expected \[2, 1\]"):
            self._step(value_alt=torch.ones(2))
        with pytest.raises(ValueError, match=r"v_dagger_base has shape \[1, 1\]; expected \[2, 1\]"):
            self._step(v_dagger_base=torch.ones(1, 1))

    @pytest.mark.parametrize("monotone_guard", [False, True])
    def test_one_candidate_equals_a_duplicated_one(self, monotone_guard):
        # one decision for K = 1 and K = 2: a duplicated candidate gives every output of the single one, the
        # rho diagnostic included (they differed with monotone_guard and a NaN value before one implementation)
        value_base = torch.tensor([[2.0], [NAN], [0.5], [INF]])
        kw = dict(
            value_alt=torch.ones(4, 1),
            is_init=torch.zeros(4, 1, dtype=torch.bool),
            step=torch.zeros(4, 1, dtype=torch.int64),
            base_count=torch.zeros(4, 1, dtype=torch.int64),
            v_dagger_alt=torch.ones(4, 1),
            action_alt=-torch.ones(4, 1),
            rho_fn=lambda t: 0.5 ** t.double(),
            uniform=torch.full((4, 1), 0.2),
            nu=0.01,
            monotone_guard=monotone_guard,
        )
        one = multicalf_step(
            action_base=torch.ones(4, 1),
            value_base=value_base,
            v_dagger_base=torch.ones(4, 1),
            value_base_init=torch.ones(4, 1),
            **kw,
        )
        two = multicalf_step(
            action_base=torch.ones(4, 2, 1),
            value_base=value_base.expand(4, 2),
            v_dagger_base=torch.ones(4, 2),
            value_base_init=torch.ones(4, 2),
            **kw,
        )
        for name in ("action", "use_base", "nonfinite", "rho", "next_step", "next_base_count", "next_v_dagger_alt"):
            assert torch.equal(getattr(one, name), getattr(two, name)), name
        assert torch.equal(one.next_v_dagger_base.expand(4, 2), two.next_v_dagger_base)
        assert one.choice.flatten().tolist() == [0, 1, 1, 1]
        assert two.choice.flatten().tolist() == [0, 2, 2, 2]
        expected_rho = [1.0, 0.0, 0.0, 0.0] if monotone_guard else [1.0, 1.0, 1.0, 1.0]
        assert one.rho.flatten().tolist() == expected_rho

    def test_action_shapes_must_match(self):
        with pytest.raises(ValueError, match=r"same shape; got \(2, 1\) \(base\) and \(2, 3\)"):
            self._step(action_alt=torch.zeros(2, 3))

    def test_multi_dim_action(self):
        out = self._step(action_base=torch.ones(2, 2, 3), action_alt=torch.zeros(2, 2, 3))
        assert out.action[:, 0, 0].tolist() == [0.0, 1.0]
        assert out.action.shape == (2, 2, 3)

    def test_nonfinite_flag(self):
        out = self._step(value_alt=torch.tensor([[math.nan], [1.0]]))
        assert out.nonfinite.flatten().tolist() == [True, False]
        assert out.use_base.flatten().tolist() == [False, True]
