"""reaching_times and empirical_cdf: by hand, at the edges (d = d*, never reached, last step) and against a loop."""

from __future__ import annotations

import pytest
import torch

from torchrl_multicalf.evaluation.guarantees import empirical_cdf, reaching_times


def reaching_times_loop(d: list[list[float]], d_star: float) -> list[int]:
    """The definition literally: the first t with d[t'] <= d* for every t' >= t, -1 if the last step is above."""
    out = []
    for row in d:
        if row[-1] > d_star:
            out.append(-1)
        else:
            out.append(next(t for t in range(len(row)) if all(v <= d_star for v in row[t:])))
    return out


class TestReachingTimes:
    def test_docstring_example(self):
        d = torch.tensor([[3.0, 0.5, 2.0, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 2.0]])
        assert reaching_times(d, 0.5).tolist() == [3, 1, -1]

    def test_edges(self):
        d = torch.tensor(
            [
                [0.0, 0.0, 0.0, 0.0],  # never above: reached at 0
                [1.0, 1.0, 1.0, 1.0],  # always above: not reached
                [1.0, 1.0, 1.0, 0.0],  # only the last step inside: reached at T - 1
                [0.0, 1.0, 0.0, 0.0],  # inside, out, back in: counted from the return
                [0.5, 0.5, 0.5, 0.5],  # exactly d*: inside (d <= d*)
                [0.0, 0.0, 0.0, 0.6],  # leaves at the last step: not reached
            ]
        )
        assert reaching_times(d, 0.5).tolist() == [0, -1, 3, 2, 0, -1]

    def test_dtype_and_shapes(self):
        d = torch.tensor([[2.0, 0.0, 0.0]])
        assert reaching_times(d, 0.1).dtype == torch.int64
        assert reaching_times(torch.tensor([2.0, 2.0, 0.0]), 0.1).tolist() == 2  # one episode, [T]
        batched = torch.tensor([[[2.0, 0.0], [0.0, 0.0]], [[0.0, 2.0], [2.0, 2.0]]])  # [2, 2, T]
        assert reaching_times(batched, 0.1).tolist() == [[1, 0], [-1, -1]]
        assert reaching_times(torch.zeros(0, 5), 0.1).shape == (0,)

    def test_float64_and_integer_d_star(self):
        d = torch.tensor([[3.0, 1.0, 0.0]], dtype=torch.float64)
        assert reaching_times(d, 1).tolist() == [1]
        assert reaching_times(d, 0).tolist() == [2]

    def test_against_the_definition(self):
        g = torch.Generator().manual_seed(0)
        d = (torch.rand(300, 12, generator=g) < 0.3).float() * torch.rand(300, 12, generator=g)
        d_star = 0.2
        got = reaching_times(d, d_star).tolist()
        assert got == reaching_times_loop(d.tolist(), d_star)
        assert -1 in got and 0 in got and len(set(got)) > 5  # every kind of episode was drawn

    def test_nan_distance_is_outside_the_goal(self):
        nan = float("nan")
        d = torch.tensor([[0.0, nan, 0.0], [0.0, 0.0, nan], [nan, 0.0, 0.0]])
        assert reaching_times(d, 0.5).tolist() == [2, -1, 1]

    def test_no_time_steps(self):
        with pytest.raises(ValueError, match=r"goal_distance must have at least one time step; got shape \[2, 0\]"):
            reaching_times(torch.zeros(2, 0), 0.5)


class TestEmpiricalCdf:
    def test_docstring_example(self):
        assert empirical_cdf(torch.tensor([0, 2, 5, -1]), [0, 2, 10]) == [0.25, 0.5, 0.75]

    def test_by_hand(self):
        times = torch.tensor([3, 3, 0, -1, 7, 1, -1, 2])  # 6 of 8 reached
        grid = [-1, 0, 1, 2, 3, 6, 7, 100]
        assert empirical_cdf(times, grid) == [0.0, 1 / 8, 2 / 8, 3 / 8, 5 / 8, 5 / 8, 6 / 8, 6 / 8]

    def test_python_floats(self):
        out = empirical_cdf(torch.tensor([1, 2, 3]), (1, 2))
        assert [type(v) for v in out] == [float, float]
        assert out == pytest.approx([1 / 3, 2 / 3], abs=1e-16)

    def test_unreached_never_count(self):
        assert empirical_cdf(torch.tensor([-1, -1]), [0, 10**9]) == [0.0, 0.0]

    def test_empty_grid(self):
        assert empirical_cdf(torch.tensor([0, 1]), []) == []

    def test_of_reaching_times(self):
        d = torch.tensor([[1.0, 0.0, 0.0], [1.0, 1.0, 0.0], [1.0, 1.0, 1.0], [0.0, 0.0, 0.0]])
        times = reaching_times(d, 0.5)
        assert times.tolist() == [1, 2, -1, 0]
        assert empirical_cdf(times, range(3)) == [0.25, 0.5, 0.75]
