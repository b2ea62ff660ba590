import math

import pytest
import torch

from torchrl_multicalf.objectives import LagrangeMultiplier


class TestLagrangeMultiplier:
    def test_published_defaults(self):
        lam = LagrangeMultiplier()
        assert (lam.epsilon, lam.lr, lam.lambda_max, lam().item()) == (0.05, 0.1, 1e4, 0.0)

    def test_three_updates_by_hand(self):
        # epsilon 0.25, lr 0.5 (dyadic, so float32 is exact): 0 -> 0.25 -> 0.375 -> 0.25
        lam = LagrangeMultiplier(0.25, lr=0.5, lambda_max=10.0)
        assert [lam.update(c) for c in (0.75, 0.5, 0.0)] == [0.25, 0.375, 0.25]
        assert lam().item() == 0.25

    def test_three_updates_with_the_published_rates(self):
        # 0 + 0.1 * (0.55 - 0.05) = 0.05; 0.05 + 0.1 * 0.2 = 0.07; 0.07 + 0.1 * (0 - 0.05) = 0.065 (float32)
        lam = LagrangeMultiplier()
        values = [lam.update(c) for c in (0.55, 0.25, 0.0)]
        assert values == pytest.approx([0.05, 0.07, 0.065], abs=1e-8)

    def test_projection_at_zero(self):
        lam = LagrangeMultiplier()
        assert lam.update(0.0) == 0.0  # not -0.005
        lam = LagrangeMultiplier(0.5, lr=0.5, initial=0.125)
        assert lam.update(0.0) == 0.0  # not -0.125

    def test_projection_at_lambda_max(self):
        lam = LagrangeMultiplier(0.0, lr=0.5, lambda_max=1.0, initial=0.75)
        assert [lam.update(1.0), lam.update(1.0)] == [1.0, 1.0]  # not 1.25, 1.75

    def test_no_upper_bound(self):
        lam = LagrangeMultiplier(0.0, lr=1.0, lambda_max=math.inf)
        assert [lam.update(4.0), lam.update(4.0)] == [4.0, 8.0]

    def test_tensor_estimates(self):
        lam = LagrangeMultiplier(0.0, lr=1.0)
        assert lam.update(torch.tensor(0.5)) == 0.5
        assert lam.update(torch.tensor([0.25], dtype=torch.float64)) == 0.75
        with pytest.raises(ValueError, match=r"cost_estimate must be a scalar; got shape \[2\]"):
            lam.update(torch.tensor([0.0, 1.0]))

    def test_nan_estimate_leaves_the_value(self):
        lam = LagrangeMultiplier(0.0, lr=1.0, initial=0.5)
        with pytest.raises(ValueError, match="cost_estimate must be finite; got nan"):
            lam.update(float("nan"))
        assert lam().item() == 0.5

    def test_a_buffer_without_gradient(self):
        lam = LagrangeMultiplier()
        assert list(lam.parameters()) == []
        assert [name for name, _ in lam.named_buffers()] == ["value"]
        lam.update(1.0)
        assert not lam().requires_grad

    def test_state_dict_round_trip(self):
        lam = LagrangeMultiplier(0.25, lr=0.5)
        lam.update(1.0)
        restored = LagrangeMultiplier(0.25, lr=0.5)
        restored.load_state_dict(lam.state_dict())
        assert restored().item() == 0.375

    def test_repr(self):
        assert repr(LagrangeMultiplier(0.25, lr=0.5, initial=0.125)) == (
            "LagrangeMultiplier(epsilon=0.25, lr=0.5, lambda_max=10000.0, value=0.125)"
        )

    @pytest.mark.parametrize(
        ("kwargs", "error", "match"),
        [
            ({"lr": -1}, ValueError, "lr must be positive and finite; got -1"),
            ({"lr": 0.0}, ValueError, "lr must be positive and finite; got 0.0"),
            ({"lr": math.inf}, ValueError, "lr must be positive and finite; got inf"),
            (
                {"epsilon": -0.1},
                ValueError,
                r"epsilon must be a finite number >= 0 \(the budget on the cost\); got -0.1",
            ),
            ({"lambda_max": 0}, ValueError, r"lambda_max must be positive \(math.inf for no upper bound\); got 0"),
            ({"initial": 2.0, "lambda_max": 1.0}, ValueError, r"initial must be in \[0, lambda_max\] = \[0, 1.0\]"),
            ({"initial": -1.0}, ValueError, r"initial must be in \[0, lambda_max\]"),
            ({"lr": "0.1"}, TypeError, "lr must be a number; got '0.1'"),
            ({"epsilon": True}, TypeError, "epsilon must be a number; got True"),
            ({"lr": math.nan}, ValueError, "lr must be positive and finite; got nan"),
            ({"epsilon": math.nan}, ValueError, "epsilon must be a finite number >= 0"),
        ],
    )
    def test_bad_arguments(self, kwargs, error, match):
        with pytest.raises(error, match=match):
            LagrangeMultiplier(**kwargs)
