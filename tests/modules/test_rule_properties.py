"""MultiCALFRule against a plain Python reference loop of Algorithm 1 (property-based, with hypothesis).

The reference below is written from the paper's Algorithm 1, per env and per step, in numpy float32
scalars (IEEE single precision, the rule's dtype: each ``-``, ``/``, ``+`` and comparison rounds the
same way), so the decisions and the best-seen values can be compared bit for bit:

* at an episode start (``is_init``): ``v_dagger := V`` for both critics (``-inf`` for a non-finite
  ``V``), ``step := 0``, ``base_count := 0``, ``V_b(S_0) := V_b``;
* ``rho_t = p_relax * decay**step`` in float64 (``0`` with ``monotone_guard`` unless ``V_b`` is finite and
  ``V_b >= V_b(S_0)``: the base is not eligible there);
* ``r = (V - v_dagger) / (|v_dagger| + 1e-8)`` ("relative") or ``(V - v_dagger) / v_dagger`` ("paper");
* ``use_base = (U < rho) and (r_base > r_alt)`` and both values finite;
* ``v_dagger := V`` where ``V - v_dagger >= nu`` and ``V`` is finite;
* ``base_count += use_base``; ``step += 1`` on every call.

The acceptance probability is computed in float64 and compared with the float32 coin in float64; its last
bit may differ between libm implementations of ``pow``, so the rule's float64 ``rho`` is checked against
``p_relax * decay**step`` to float64 precision, and the coin comparison then uses that float64 value. The
``rho`` diagnostic is the float32 cast of it.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from torchrl_multicalf.modules.rule import MultiCALFRule
from torchrl_multicalf.schedules import GeometricRelax

F32 = np.float32
EPS = F32(1e-8)
NAN, INF = float("nan"), float("inf")

# critic values: a small pool makes ties and repeated values frequent; zeros of both signs, negatives,
# non-finite values and float32 numbers of any size
special = st.sampled_from([0.0, -0.0, 1.0, -1.0, 2.0, 0.5, -0.5, 10.0, -10.0, 1e-8, NAN, INF, -INF])
values = st.one_of(special, special, st.floats(-1e4, 1e4, width=32), st.floats(width=32, allow_nan=False))
coins = st.one_of(st.sampled_from([0.0, 0.25, 0.5, 0.75, 0.999]), st.floats(0.0, 1.0, exclude_max=True, width=32))
batch_shapes = st.one_of(
    st.just(()),
    st.tuples(st.integers(1, 4)),
    st.tuples(st.integers(1, 3), st.integers(1, 3)),
)


def finite(v: np.float32) -> bool:
    return bool(np.isfinite(v))


def ratio(delta: np.float32, v_dagger: np.float32, improvement: str) -> np.float32:
    if improvement == "paper":
        return F32(delta / v_dagger)
    return F32(delta / F32(abs(v_dagger) + EPS))


class Reference:
    """Algorithm 1 for one env, one step at a time, starting from the primer's zero state."""

    def __init__(
        self, *, p_relax: float, decay: float, nu: float, improvement: str, monotone_guard: bool, commit: int = 1
    ):
        self.p_relax, self.decay, self.nu = p_relax, decay, F32(nu)
        self.improvement, self.monotone_guard, self.commit = improvement, monotone_guard, commit
        self.v_dagger_base = self.v_dagger_alt = self.value_base_init = F32(0.0)
        self.step = self.base_count = self.commit_left = 0

    def start(self, value_base, value_alt, is_init: bool) -> None:
        """An episode (re)starts where ``is_init`` is set."""
        if is_init:
            vb, va = F32(value_base), F32(value_alt)
            self.v_dagger_base = vb if finite(vb) else F32(-INF)
            self.v_dagger_alt = va if finite(va) else F32(-INF)
            self.step, self.base_count, self.commit_left = 0, 0, 0
            self.value_base_init = vb

    def rho(self, value_base) -> float:
        if self.monotone_guard and not (finite(F32(value_base)) and F32(value_base) >= self.value_base_init):
            return 0.0
        return self.p_relax * self.decay**self.step

    def decide(self, value_base, value_alt, uniform, rho) -> bool:
        """One decision with the coin ``uniform`` and the float64 acceptance probability ``rho``."""
        vb, va, u = F32(value_base), F32(value_alt), F32(uniform)
        delta_base, delta_alt = F32(vb - self.v_dagger_base), F32(va - self.v_dagger_alt)
        r_base = ratio(delta_base, self.v_dagger_base, self.improvement)
        r_alt = ratio(delta_alt, self.v_dagger_alt, self.improvement)
        use_base = bool(float(u) < rho) and bool(r_base > r_alt) and finite(vb) and finite(va)
        # commit=k: an accepted base action commits k - 1 more base steps, while the values stay finite (and the
        # base has not fallen below V_b(S_0) under monotone_guard)
        eligible = finite(vb) and (not self.monotone_guard or bool(vb >= self.value_base_init))
        committed = self.commit_left > 0 and eligible and finite(va)
        accepted = use_base and not committed
        self.commit_left = self.commit_left - 1 if committed else (self.commit - 1 if accepted else 0)
        use_base = use_base or committed
        if delta_base >= self.nu and finite(vb):
            self.v_dagger_base = vb
        if delta_alt >= self.nu and finite(va):
            self.v_dagger_alt = va
        self.base_count += use_base
        self.step += 1
        return use_base


def bits(x: torch.Tensor) -> list[int]:
    return x.contiguous().view(torch.int32).flatten().tolist()


@settings(max_examples=400, deadline=None)
@given(
    data=st.data(),
    batch=batch_shapes,
    steps=st.integers(1, 12),
    p_relax=st.one_of(st.sampled_from([0.0, 0.5, 0.8, 1.0]), st.floats(0.0, 1.0)),
    decay=st.one_of(st.sampled_from([0.0, 0.5, 0.9, 0.99]), st.floats(0.0, 1.0, exclude_max=True)),
    nu=st.one_of(st.sampled_from([1e-6, 0.01, 0.5, 1.0]), st.floats(1e-6, 100.0)),
    improvement=st.sampled_from(["relative", "paper"]),
    monotone_guard=st.booleans(),
    commit=st.sampled_from([1, 1, 2, 5]),
)
def test_rule_matches_reference_loop(data, batch, steps, p_relax, decay, nu, improvement, monotone_guard, commit):
    n = math.prod(batch)
    shape = (*batch, 1)
    draw_grid = lambda elements: data.draw(  # noqa: E731
        st.lists(st.lists(elements, min_size=n, max_size=n), min_size=steps, max_size=steps)
    )
    value_base, value_alt = draw_grid(values), draw_grid(values)
    is_init, uniform = draw_grid(st.booleans()), draw_grid(coins)

    rule = MultiCALFRule(
        relax=GeometricRelax(p_relax=p_relax, decay=decay),
        nu=nu,
        improvement=improvement,
        monotone_guard=monotone_guard,
        commit=commit,
    )
    options = dict(
        p_relax=p_relax, decay=decay, nu=nu, improvement=improvement, monotone_guard=monotone_guard, commit=commit
    )
    refs = [Reference(**options) for _ in range(n)]
    state = rule.zero_state(torch.Size(batch))
    action_base = torch.arange(1.0, 2 * n + 1).reshape(*batch, 2) if batch else torch.tensor([1.0, 2.0])
    action_alt = -action_base

    def tensor(rows, t, dtype=torch.float32):
        return torch.tensor(rows[t], dtype=dtype).reshape(shape)

    with np.errstate(all="ignore"):
        for t in range(steps):
            vb, va = tensor(value_base, t), tensor(value_alt, t)
            init, u = tensor(is_init, t, torch.bool), tensor(uniform, t)
            action, diag, state = rule(action_base, action_alt, vb, va, init, state, uniform=u)
            rho = diag["rho"].flatten().tolist()
            expected_use, expected_rho = [], []
            for e, ref in enumerate(refs):
                ref.start(value_base[t][e], value_alt[t][e], is_init[t][e])
                expected_rho.append(ref.rho(value_base[t][e]))
                expected_use.append(ref.decide(value_base[t][e], value_alt[t][e], uniform[t][e], expected_rho[-1]))
            where = f"step {t} of {steps}, batch {batch}"
            assert rho == pytest.approx(expected_rho, rel=1e-6, abs=1e-44), where
            assert diag["use_base"].flatten().tolist() == expected_use, where
            assert state["step"].flatten().tolist() == [ref.step for ref in refs], where
            assert state["base_count"].flatten().tolist() == [ref.base_count for ref in refs], where
            if commit > 1:
                assert state["commit_left"].flatten().tolist() == [ref.commit_left for ref in refs], where
            ref_vdb = torch.tensor(np.array([ref.v_dagger_base for ref in refs], dtype=np.float32))
            ref_vda = torch.tensor(np.array([ref.v_dagger_alt for ref in refs], dtype=np.float32))
            assert bits(state["v_dagger_base"]) == bits(ref_vdb), where
            assert bits(state["v_dagger_alt"]) == bits(ref_vda), where
            ref_init = torch.tensor(np.array([ref.value_base_init for ref in refs], dtype=np.float32))
            assert torch.equal(state["value_base_init"].flatten().isnan(), ref_init.isnan()), where
            assert torch.equal(state["value_base_init"].flatten().nan_to_num(), ref_init.nan_to_num()), where
            # the executed action is the chosen branch's
            mask = diag["use_base"] if batch else diag["use_base"].expand(2)
            assert torch.equal(action, torch.where(mask, action_base, action_alt)), where
