"""The builders and summaries of the guarantee checks: the stress-case pieces, the closed-form d_max, the counts."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest
import torch
from omegaconf import OmegaConf
from tensordict import TensorDict

from studies.guarantees.checks import (
    CONFIG,
    AntiSwingController,
    NegatedValue,
    d_max_guarded,
    goal_summary,
    guarded_multicalf,
    linear_components,
    linear_env,
    linear_rollout,
    pendulum_bases,
    pendulum_rollout,
    scalar_summaries,
)
from torchrl_multicalf import GeometricRelax
from torchrl_multicalf.controllers.double_integrator_lqr import DoubleIntegratorLQR
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs.goal_distance import BoxGoalDistance
from torchrl_multicalf.evaluation.stats import clopper_pearson
from torchrl_multicalf.testing import LinearValue

ROOT = Path(__file__).resolve().parents[3]


@pytest.fixture
def cfg():
    return OmegaConf.load(CONFIG)


def test_linear_components(cfg):
    lqr, base, alt, cert = linear_components(cfg)
    ref = DoubleIntegratorLQR(dt=0.1, r=0.1)
    assert torch.equal(lqr.K, ref.K) and torch.equal(lqr.P, ref.P)
    x = torch.tensor([0.3, -0.2])
    assert torch.equal(base[0].control(x), ref.controller(target=[1.0, 0.0]).control(x))
    assert torch.equal(base[1].value(x), ref.value(center=[1.0, 0.0]).value(x))
    assert torch.equal(alt[0].control(x), ref.controller().control(x))
    assert torch.equal(alt[1].value(x), ref.value().value(x))
    ref_cert = ref.certificate(w_max=0.002, goal_radius=0.1, horizon=801)
    assert cert.tau_f(0.5, 0.02) == ref_cert.tau_f(0.5, 0.02)
    assert torch.equal(cert.betas(0.5), ref_cert.betas(0.5))


def test_linear_env_is_seeded_and_sized(cfg):
    cfg.env.num_envs = 5
    a, b = linear_env(cfg).reset(), linear_env(cfg).reset()
    assert a["observation"].shape == (5, 2)
    assert torch.equal(a["observation"], b["observation"])
    assert a["observation"].abs().max() <= cfg.env.x0_max
    cfg.env.seed = 1
    assert not torch.equal(linear_env(cfg).reset()["observation"], a["observation"])


def test_linear_rollout_is_the_envs_rollout(cfg):
    _, _, alt, _ = linear_components(cfg)
    cfg.env.num_envs, cfg.env.horizon = 4, 30
    ro = linear_rollout(cfg, alt[0])
    expected = linear_env(cfg).rollout(30, alt[0])
    assert ro.batch_size == torch.Size([4, 30])
    assert torch.equal(ro["next", "observation"], expected["next", "observation"])


def test_d_max_guarded_closed_form():
    cfg = OmegaConf.create({"base": {"target": [1.0, 0.0]}, "env": {"w_max": 0.01, "goal_radius": 0.1}})
    A = torch.tensor([[1.0, 0.1], [0.0, 1.0]])
    B = torch.tensor([[0.0], [0.1]])
    K = torch.tensor([[2.0, 3.0]])
    x0 = torch.tensor([[0.5, 0.5], [0.0, 0.05], [2.0, 0.0]])
    a, b, k, x = (m.double().numpy() for m in (A, B, K, x0))
    c = np.array([1.0, 0.0])
    reach = np.linalg.norm(a - b @ k, 2) * np.linalg.norm(x - c, axis=1) + np.linalg.norm(a @ c) + np.sqrt(2) * 0.01
    expected = np.maximum(np.maximum(np.linalg.norm(x, axis=1) - 0.1, 0.0), np.maximum(reach - 0.1, 0.0))
    out = d_max_guarded(cfg, A, B, K, x0)
    assert out.dtype == torch.float64
    assert out.tolist() == pytest.approx(expected.tolist(), rel=1e-12, abs=1e-15)


def test_scalar_summaries_drop_the_lists():
    results = {"a": {"policy": "a", "rate": 0.5, "counts": [1, 2]}, "b": {"policy": "b", "x": (1, 2)}}
    assert scalar_summaries(results) == {"a": {"policy": "a", "rate": 0.5}, "b": {"policy": "b", "x": (1, 2)}}


def test_goal_summary_with_base_actions():
    # 3 episodes of 4 steps; goal distances at t = 0..4
    d = torch.tensor([[0.5, 0.2, 0.0, 0.0, 0.0], [0.5, 0.4, 0.3, 0.2, 0.1], [0.1, 0.0, 0.05, 0.0, 0.0]])
    use = torch.tensor([[1, 1, 0, 0], [0, 0, 0, 0], [0, 1, 0, 1]], dtype=torch.bool)
    ro = TensorDict(
        {
            "goal_distance": d[:, :-1, None],
            "next": {"goal_distance": d[:, 1:, None]},
            "multicalf": {"use_base": use[..., None]},
        },
        batch_size=[3, 4],
    )
    cfg = OmegaConf.create({"check": {"level": 0.95, "d_star": 0.15}})
    summary, dist = goal_summary("mc", ro, cfg, GeometricRelax(0.8, 0.5))
    assert torch.equal(dist, d)
    lo, hi = clopper_pearson(2, 3, level=0.95)
    assert summary == {
        "policy": "mc",
        "episodes": 3,
        "reached_G": 2,
        "rate": 2 / 3,
        "ci_low": lo,
        "ci_high": hi,
        "max_distance_mean": float(torch.tensor([0.5, 0.5, 0.1]).mean()),
        "reaching_time_d_star": [2, 4, 0],
        "max_distance": [0.5, 0.5, float(torch.tensor(0.1))],
        "base_count_mean": 4 / 3,
        "base_count_max": 2,
        "base_count_p99": float(torch.quantile(torch.tensor([2.0, 0.0, 2.0], dtype=torch.float64), 0.99)),
        "relax_total": 1.6,
        "last_base_step_max": 3,
        "last_base_step": [1, -1, 3],
        "last_base_step_mean": 2.0,
        "base_count": [2, 0, 2],
    }
    single, _ = goal_summary("alt", ro, cfg)
    assert "base_count" not in single and single["reached_G"] == 2


def test_anti_swing_pumps_away_from_upright():
    ctrl = AntiSwingController(gain=2.0)
    swing = EnergySwingUpController(gain=2.0)
    obs = torch.tensor([[-1.0, 0.0, 1.0], [-1.0, 0.0, -1.0], [1.0, 0.0, 0.0], [0.0, 1.0, 3.0]])
    expected = (2.0 * torch.sign(obs[:, 2:3] * swing.energy(obs) + 1e-6)).clamp(-2.0, 2.0)
    assert torch.equal(ctrl.torque(obs), expected)
    assert ctrl.torque(obs).flatten().tolist() == [-2.0, 2.0, 2.0, -2.0]  # at rest upright: the +1e-6 kick


def test_negated_value():
    value = LinearValue([1.0, -2.0], bias=0.5)
    neg = NegatedValue(value)
    assert (neg.in_keys, neg.out_keys) == (list(value.in_keys), list(value.out_keys))
    td = TensorDict({"observation": torch.tensor([[1.0, 2.0], [0.0, -1.0]])}, batch_size=[2])
    assert neg(td.clone())["state_value"].flatten().tolist() == [2.5, -2.5]


def test_guarded_multicalf(cfg):
    _, base, alt, _ = linear_components(cfg)
    relax = GeometricRelax(0.5, 0.9)
    for guard in (False, True):
        policy = guarded_multicalf(cfg, base, alt, relax, guard)
        options = policy.rule.options
        assert options.relax is relax and options.monotone_guard is guard
        assert (options.nu, options.improvement) == (0.01, "relative")
        assert policy.base_actor is base[0] and policy.alt_actor is alt[0]


def test_pendulum_bases(cfg):
    bases = pendulum_bases(cfg, ROOT)
    assert list(bases) == ["TD3", "bad"]
    actor, critic = bases["bad"]
    assert isinstance(actor, AntiSwingController) and actor.gain == 2.0
    assert isinstance(critic, NegatedValue)
    cfg.pendulum.bases = ["sac"]
    with pytest.raises(ValueError, match=re.escape("pendulum.bases: expected entries from ['td3', 'bad']; got 'sac'")):
        pendulum_bases(cfg, ROOT)
    cfg.pendulum.bases = []
    with pytest.raises(ValueError, match="expected at least one of"):
        pendulum_bases(cfg, ROOT)


def test_pendulum_rollout_is_deterministic_and_has_the_goal_distance(cfg):
    cfg.pendulum.num_envs, cfg.pendulum.horizon = 3, 12
    goal = BoxGoalDistance(list(cfg.pendulum.goal_center), list(cfg.pendulum.goal_half_widths))
    a = pendulum_rollout(cfg, EnergySwingUpController(), goal)
    b = pendulum_rollout(cfg, EnergySwingUpController(), goal)
    assert a.batch_size == torch.Size([3, 12])
    assert torch.equal(a["next", "observation"], b["next", "observation"])
    assert torch.equal(a["next", "goal_distance"], b["next", "goal_distance"])
