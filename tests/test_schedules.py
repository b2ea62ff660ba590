"""Relax schedules: values, sums, validation and the Corollary 1 bound."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_multicalf.schedules import GeometricRelax, PolynomialRelax, RelaxSchedule


class TestGeometricRelax:
    def test_values(self):
        relax = GeometricRelax(p_relax=0.5, decay=0.5)
        rho = relax(torch.tensor([[0], [1], [3]]))
        assert rho.flatten().tolist() == [0.5, 0.25, 0.0625]
        assert rho.shape == (3, 1)

    def test_total_is_the_series(self):
        relax = GeometricRelax(p_relax=0.8, decay=0.99)
        assert relax.total() == pytest.approx(80.0)
        series = relax(torch.arange(20_000)).double().sum().item()
        assert series == pytest.approx(80.0, rel=1e-4)

    def test_defaults_are_the_papers(self):
        relax = GeometricRelax()
        assert (relax.p_relax, relax.decay) == (0.8, 0.99)

    @pytest.mark.parametrize("decay", [1.0, 1.5, -0.1, float("nan"), float("inf"), float("-inf")])
    def test_non_summable_decay(self, decay):
        with pytest.raises(ValueError, match=r"decay must be in \[0, 1\) .*summable \(Theorem 1\)"):
            GeometricRelax(decay=decay)

    @pytest.mark.parametrize("p", [-0.1, 1.1, float("nan"), True])
    def test_p_relax_range(self, p):
        with pytest.raises(ValueError, match=r"p_relax must be a probability in \[0, 1\]"):
            GeometricRelax(p_relax=p)

    def test_float_step_rejected(self):
        with pytest.raises(TypeError, match="step must be an integer tensor"):
            GeometricRelax()(torch.zeros(2))

    def test_survival_is_the_product(self):
        relax = GeometricRelax(p_relax=0.5, decay=0.5)
        expected = math.prod(1 - 0.5 * 0.5**k for k in range(2, 200))
        assert relax.survival(2) == pytest.approx(expected, rel=1e-12)

    def test_corollary1_bound_below_survival(self):
        for p, lam in [(0.8, 0.99), (1.0, 0.9), (0.2, 0.5)]:
            relax = GeometricRelax(p_relax=p, decay=lam)
            for t in [1, 2, 10, 100, 500]:
                assert relax.corollary1_bound(t) <= relax.survival(t) + 1e-12

    def test_corollary1_bound_needs_t_ge_1(self):
        with pytest.raises(ValueError, match="t >= 1"):
            GeometricRelax().corollary1_bound(0)


class TestPolynomialRelax:
    def test_values_and_total(self):
        relax = PolynomialRelax(p_relax=0.5, power=2.0)
        assert relax(torch.tensor([0, 1, 2])).tolist() == pytest.approx([0.5, 0.125, 0.5 / 9])
        assert relax.total() == pytest.approx(0.5 * math.pi**2 / 6, rel=1e-10)

    def test_total_other_power(self):
        assert PolynomialRelax(p_relax=1.0, power=4.0).total() == pytest.approx(math.pi**4 / 90, rel=1e-10)

    def test_total_near_one(self):
        # zeta(s) ~ 1 / (s - 1) + Euler-Mascheroni near s = 1
        assert PolynomialRelax(p_relax=1.0, power=1.0001).total() == pytest.approx(1e4 + 0.5772, rel=1e-8)

    def test_total_large_power(self):
        # only rho_0 = p_relax is left: 0.5 * (1 + 2**-60 + ...)
        assert PolynomialRelax(p_relax=0.5, power=60.0).total() == 0.5

    @pytest.mark.parametrize("power", [1.0, 0.5, -2.0, float("nan"), float("-inf")])
    def test_non_summable_power(self, power):
        with pytest.raises(ValueError, match=rf"power must be in \(1, inf\) .*summable \(Theorem 1\); got {power}\."):
            PolynomialRelax(power=power)

    def test_infinite_power(self):
        # power = inf used to be accepted, with total() = nan
        with pytest.raises(ValueError, match=r"power must be in \(1, inf\) .*; got inf\."):
            PolynomialRelax(power=float("inf"))

    @pytest.mark.parametrize("p", [float("inf"), float("-inf"), float("nan")])
    def test_non_finite_p_relax(self, p):
        with pytest.raises(ValueError, match=rf"p_relax must be a probability in \[0, 1\]; got {p}\."):
            PolynomialRelax(p_relax=p)


class TestRelaxSchedule:
    def test_subclass(self):
        class Window(RelaxSchedule):
            def rho(self, step):
                return (step < 3).float() * 0.5

            def total(self):
                return 1.5

        w = Window()
        assert w(torch.arange(5)).tolist() == [0.5, 0.5, 0.5, 0.0, 0.0]
        assert w.survival(0) == pytest.approx(0.125)

    def test_abstract(self):
        with pytest.raises(TypeError):
            RelaxSchedule()  # type: ignore[abstract]


class TestBudgetAndHorizon:
    @pytest.mark.parametrize("budget", [0.8, 1.0, 5.0, 80.0, 1234.5])
    def test_geometric_for_budget_spends_exactly_the_budget(self, budget):
        relax = GeometricRelax.for_total(budget, p_relax=0.8)
        assert relax.total() == pytest.approx(budget, rel=1e-12)
        assert relax.p_relax == 0.8

    @pytest.mark.parametrize("budget", [0.9, 2.0, 10.0])
    def test_polynomial_for_budget_spends_the_budget(self, budget):
        relax = PolynomialRelax.for_budget(budget, p_relax=0.8)
        assert relax.total() == pytest.approx(budget, rel=1e-9)

    @pytest.mark.parametrize("bad", [0.5, float("inf"), float("nan"), -1.0])
    def test_budget_refused(self, bad):
        with pytest.raises(ValueError, match="base_actions must be"):
            GeometricRelax.for_total(bad, p_relax=0.8)
        with pytest.raises(ValueError, match="base_actions must be"):
            PolynomialRelax.for_budget(bad if bad != 0.5 else 0.8, p_relax=0.8)

    @pytest.mark.parametrize(
        "relax",
        [GeometricRelax(0.8, 0.99), GeometricRelax(0.3, 0.5), GeometricRelax(1.0, 0.0), PolynomialRelax(0.8, 1.5)],
    )
    @pytest.mark.parametrize("eps", [0.5, 0.01, 1e-4])
    def test_horizon_is_the_first_step_below_eps(self, relax, eps):
        t = relax.horizon(eps)
        rho = relax(torch.arange(t + 1, dtype=torch.int64))
        assert bool(rho[t] < eps)
        assert t == 0 or bool((rho[:t] >= eps).all())

    def test_horizon_eps_checked(self):
        with pytest.raises(ValueError, match=r"eps must be in \(0, 1\]; got 0.0"):
            GeometricRelax().horizon(0.0)


class TestRhoPrecision:
    """rho_t is float64: the authors' code keeps a running float64 product ``rho *= lambda``."""

    def test_geometric_rho_matches_the_running_product(self):
        rho = GeometricRelax(p_relax=1.0, decay=0.999)(torch.tensor([1000]))
        assert rho.dtype == torch.float64
        running = 1.0
        for _ in range(1000):
            running *= 0.999
        # within 1e-15 relative here (6e-16 measured); a float32 rho is 1.3e-5 off, 79 coin spacings (2**-24)
        assert abs(float(rho) - running) / running < 1e-15
        float32 = float(torch.pow(torch.tensor(0.999), torch.tensor(1000.0)))
        assert abs(float32 - running) * 2**24 > 50

    def test_a_coin_between_float32_and_float64_rho_decides_as_float64(self):
        from torchrl_multicalf.functional import multicalf_select

        rho = GeometricRelax(p_relax=1.0, decay=0.999)(torch.tensor([[1000]]))
        coin = torch.tensor([[0.3677]])  # above the exact 0.367695..., below float32's 0.367700...
        one = torch.ones(1, 1)
        use, _, _ = multicalf_select(2 * one, one, one, one, rho=rho, uniform=coin, nu=0.01)
        assert use.tolist() == [[False]]
        rho32 = torch.pow(torch.tensor(0.999), torch.tensor([[1000.0]]))  # the float32 schedule of earlier versions
        use32, _, _ = multicalf_select(2 * one, one, one, one, rho=rho32, uniform=coin, nu=0.01)
        assert use32.tolist() == [[True]]

    def test_polynomial_rho_is_float64(self):
        assert PolynomialRelax(p_relax=1.0, power=2.0)(torch.tensor([2])).dtype == torch.float64


class TestHorizonMean:
    """GeometricRelax.for_horizon_mean: the CALF line's modes (a mean of rho_t over the horizon), not for_total."""

    # the published lambdas of the AUV (T = 1500) and robot (T = 1000) modes, AUV_ROBOT.md
    PUBLISHED = {
        1500: {0.10: 0.99333363, 0.35: 0.99822853, 0.50: 0.9989372, 0.70: 0.99949212, 0.95: 0.99993097},
        1000: {0.10: 0.99000043, 0.35: 0.9973425, 0.50: 0.99840551, 0.70: 0.99923798, 0.95: 0.99989642},
    }

    @pytest.mark.parametrize("horizon", [1500, 1000])
    def test_published_modes(self, horizon):
        for budget, decay in self.PUBLISHED[horizon].items():
            relax = GeometricRelax.for_horizon_mean(budget, horizon)
            assert relax.p_relax == 1.0 and round(relax.decay, len(str(decay)) - 2) == decay, budget

    @pytest.mark.parametrize("budget, horizon", [(0.10, 200), (0.35, 200), (0.70, 1000), (0.95, 1500), (0.3, 7)])
    def test_mean_is_the_budget(self, budget, horizon):
        relax = GeometricRelax.for_horizon_mean(budget, horizon)
        mean = float(relax(torch.arange(horizon)).sum()) / horizon
        assert mean == pytest.approx(budget, abs=1e-13)

        # the float64 nearest the budget: neither neighbour's mean is nearer
        def excess(d):
            return abs((1 - d**horizon) / (horizon * (1 - d)) - budget)

        d = relax.decay
        assert excess(d) <= min(excess(math.nextafter(d, 0.0)), excess(math.nextafter(d, 1.0)))

    def test_not_the_total_budget(self):
        # the page's 0.35 of T = 200 against 70 expected base actions over an unbounded episode
        assert round(GeometricRelax.for_horizon_mean(0.35, 200).decay, 5) == 0.98669
        assert round(GeometricRelax.for_total(70, p_relax=1.0).decay, 5) == 0.98571

    def test_p_relax_scales_the_mean(self):
        relax = GeometricRelax.for_horizon_mean(0.4, 100, p_relax=0.8)
        assert relax.decay == GeometricRelax.for_horizon_mean(0.5, 100).decay

    def test_smallest_budget(self):
        assert GeometricRelax.for_horizon_mean(1 / 200, 200).decay == 0.0

    @pytest.mark.parametrize(
        "budget, horizon, match",
        [
            (1.0, 200, r"budget must be in \[p_relax/horizon, p_relax\) = \[0.005, 1\)"),
            (0.001, 200, r"got 0.001"),
            (0.5, 0, "horizon must be a positive int; got 0"),
            (0.5, 2.5, "horizon must be a positive int; got 2.5"),
        ],
    )
    def test_bad_input(self, budget, horizon, match):
        with pytest.raises(ValueError, match=match):
            GeometricRelax.for_horizon_mean(budget, horizon)

    def test_for_budget_is_the_old_name_of_for_total(self):
        with pytest.warns(DeprecationWarning, match="GeometricRelax.for_budget is now for_total"):
            old = GeometricRelax.for_budget(80, p_relax=0.8)
        assert old.decay == GeometricRelax.for_total(80, p_relax=0.8).decay
