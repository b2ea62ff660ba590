"""QuadraticValue: -(x - c)' P (x - c) + offset by hand and against numpy, its keys, and the LQR cost-to-go."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModuleBase

from torchrl_multicalf.controllers import QuadraticValue
from torchrl_multicalf.controllers.lqr import lqr_gain
from torchrl_multicalf.envs.linear_system import double_integrator

P2 = [[2.0, 1.0], [1.0, 3.0]]


class TestValue:
    def test_by_hand(self):
        v = QuadraticValue(torch.tensor(P2), center=torch.tensor([1.0, -1.0]), offset=0.5)
        # e = [1, 1]: e'Pe = 2 + 1 + 1 + 3 = 7; e = [0, 0]: 0; e = [-1, 2]: 2 - 4 + 12 = 10
        x = torch.tensor([[2.0, 0.0], [1.0, -1.0], [0.0, 1.0]])
        assert v.value(x).tolist() == [[-6.5], [0.5], [-9.5]]

    def test_docstring_example(self):
        v = QuadraticValue(torch.eye(2) * 2.0, center=torch.tensor([1.0, 0.0]))
        out = v(TensorDict(observation=torch.tensor([0.0, 1.0])))
        assert out["state_value"].tolist() == [-4.0]

    def test_defaults_origin_and_no_offset(self):
        v = QuadraticValue(torch.tensor(P2))
        assert v.center.tolist() == [0.0, 0.0] and v.offset == 0.0
        assert v.value(torch.tensor([[1.0, 1.0], [0.0, 0.0]])).tolist() == [[-7.0], [0.0]]

    def test_against_numpy_on_a_batch(self):
        rng = np.random.default_rng(0)
        L = rng.normal(size=(4, 4))
        P = (L @ L.T + np.eye(4)).astype(np.float32)
        c = rng.normal(size=4).astype(np.float32)
        x = rng.normal(size=(3, 5, 4)).astype(np.float32)
        v = QuadraticValue(torch.from_numpy(P), center=torch.from_numpy(c), offset=-1.25)
        e = x - c
        ref = -np.einsum("...i,ij,...j->...", e, P, e)[..., None] - 1.25
        out = v.value(torch.from_numpy(x))
        assert out.shape == (3, 5, 1)
        np.testing.assert_allclose(out.numpy(), ref, rtol=1e-5, atol=1e-5)

    def test_non_symmetric_P_acts_as_its_symmetric_part(self):
        x = torch.tensor([[1.0, 2.0], [-3.0, 0.5]])
        skewed = QuadraticValue(torch.tensor([[2.0, 1.0], [0.0, 2.0]]))
        symmetric = QuadraticValue(torch.tensor([[2.0, 0.5], [0.5, 2.0]]))
        assert skewed.value(x).tolist() == symmetric.value(x).tolist() == [[-12.0], [-17.0]]

    def test_is_the_noiseless_lqr_cost_to_go(self):
        # x0' P x0 = sum_t x_t' Q x_t + u_t' R u_t along x_{t+1} = (A - BK) x_t, Q = I, R = 0.1
        A, B = double_integrator(0.1)
        R = torch.eye(1, dtype=torch.float64) * 0.1
        K, P = lqr_gain(A, B, R=R)
        v = QuadraticValue(P)
        for x0 in ([1.0, 0.0], [0.3, -0.7], [-2.0, 1.5]):
            x, cost = torch.tensor(x0, dtype=torch.float64), 0.0
            for _ in range(3000):
                u = -K @ x
                cost += float(x @ x + u @ R @ u)
                x = A @ x + B @ u
            assert v.value(torch.tensor(x0)).item() == pytest.approx(-cost, rel=1e-6)


class TestModule:
    def test_is_a_tensordict_module_with_its_keys(self):
        v = QuadraticValue(torch.tensor(P2))
        assert isinstance(v, TensorDictModuleBase)
        assert v.in_keys == ["observation"] and v.out_keys == ["state_value"]

    def test_forward_writes_the_value(self):
        v = QuadraticValue(torch.tensor(P2), offset=1.0)
        td = TensorDict(observation=torch.tensor([[1.0, 1.0], [1.0, 0.0]]), batch_size=[2])
        out = v(td)
        assert out is td  # written in place
        assert set(out.keys()) == {"observation", "state_value"}
        assert out["state_value"].tolist() == [[-6.0], [-1.0]]

    def test_custom_and_nested_keys(self):
        v = QuadraticValue(torch.tensor(P2), observation_key=("agent", "obs"), out_key=("agent", "v"))
        assert v.in_keys == [("agent", "obs")] and v.out_keys == [("agent", "v")]
        td = TensorDict({("agent", "obs"): torch.tensor([[0.0, 1.0]])}, batch_size=[1])
        assert v(td)["agent", "v"].tolist() == [[-3.0]]
        assert "state_value" not in td.keys()

    def test_buffers_are_float32(self):
        v = QuadraticValue(torch.tensor(P2, dtype=torch.float64), center=np.array([1.0, 2.0]), offset=np.float64(0.5))
        assert set(v.state_dict()) == {"P", "center"}
        assert v.P.dtype == v.center.dtype == torch.float32
        assert v.P.tolist() == P2 and v.center.tolist() == [1.0, 2.0]
        assert type(v.offset) is float and v.offset == 0.5

    def test_state_dict_round_trip(self):
        src = QuadraticValue(torch.tensor(P2), center=torch.tensor([1.0, 2.0]))
        dst = QuadraticValue(torch.eye(2))
        dst.load_state_dict(src.state_dict())
        x = torch.tensor([[0.5, -1.0]])
        assert dst.value(x).tolist() == src.value(x).tolist()

    def test_wrong_state_size_is_an_error(self):
        v = QuadraticValue(torch.tensor(P2))
        message = r"observation's last dimension must be 2 \(P's size\); got shape \[4, 3\]"
        with pytest.raises(ValueError, match=message):
            v.value(torch.zeros(4, 3))

    @pytest.mark.parametrize(
        ("P", "center", "message"),
        [
            ([[1.0, 0.0, 0.0]], None, r"P must be a square \[n, n\] matrix; got shape \[1, 3\]"),
            ([[1.0, 2.0], [2.0, 2.0]], None, r"P must be positive definite .* got eigenvalues \[-0\.56"),
            ([[1.0, 0.0], [0.0, 0.0]], None, r"P must be positive definite"),
            ([[1.0, 0.0], [0.0, 1.0]], [1.0], r"center must have shape \[2\] \(P's size\); got \[1\]"),
        ],
    )
    def test_bad_arguments_are_refused(self, P, center, message):
        with pytest.raises(ValueError, match=message):
            QuadraticValue(torch.tensor(P), center=None if center is None else torch.tensor(center))
