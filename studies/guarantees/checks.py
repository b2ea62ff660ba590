"""The policies, envs and per-run summaries of the guarantee checks (``studies/guarantees/verify.py``).

Every builder takes the ``studies/guarantees/conf/verify_guarantees.yaml`` config. On the linear system
(:func:`linear_components`, :func:`linear_rollout`) the base is an LQR controller steering to a wrong point
``base.target`` with critic ``-(x-c)'P(x-c)``, so it keeps looking better to the rule while it pulls away from the
goal set: a stress case; the alternative is LQR to the origin, whose certificate gives ``tau_f`` and Theorem 2's
overshoot bound in closed form (:func:`d_max_guarded`). On ``Pendulum-v1`` (:func:`pendulum_bases`,
:func:`pendulum_rollout`) the alternative is the energy swing-up controller, the bases a trained TD3 agent and a
controller that pumps energy away from upright while its critic reports progress (:class:`AntiSwingController`,
:class:`NegatedValue`). :func:`goal_summary` gives one policy's goal-reaching rate and base-action counts;
:mod:`~studies.guarantees.report` runs the checks and writes the report.
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, EnvBase, ExplorationType, InitTracker, Transform, TransformedEnv, set_exploration_type

from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.agents.components import resolve
from torchrl_multicalf.agents.loaders import load_td3, load_value
from torchrl_multicalf.cli import config_key
from torchrl_multicalf.controllers.double_integrator_lqr import DoubleIntegratorLQR
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.controllers.lqr import LQRController
from torchrl_multicalf.controllers.lqr_certificate import LQRCertificate
from torchrl_multicalf.controllers.quadratic_value import QuadraticValue
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.goal_distance import BoxGoalDistance
from torchrl_multicalf.envs.linear_system import LinearSystemEnv, double_integrator
from torchrl_multicalf.evaluation.guarantees import reaching_times
from torchrl_multicalf.evaluation.stats import clopper_pearson
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.schedules import RelaxSchedule

#: The study's Hydra config.
CONFIG = Path(__file__).resolve().parent / "conf" / "verify_guarantees.yaml"

__all__ = [
    "AntiSwingController",
    "NegatedValue",
    "d_max_guarded",
    "goal_summary",
    "guarded_multicalf",
    "linear_components",
    "linear_env",
    "linear_rollout",
    "pendulum_bases",
    "pendulum_rollout",
    "scalar_summaries",
]

Policy = tuple[TensorDictModuleBase, TensorDictModuleBase]


def linear_components(
    cfg: DictConfig,
) -> tuple[
    DoubleIntegratorLQR, tuple[LQRController, QuadraticValue], tuple[LQRController, QuadraticValue], LQRCertificate
]:
    """The LQR design, the base (LQR steering to ``base.target``, with its cost-to-go), the alternative (LQR to the
    origin) and the alternative's certificate.

    Args:
        cfg (DictConfig): the ``studies/guarantees/conf/verify_guarantees.yaml`` config (``env``, ``base``).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.load(CONFIG)
        >>> lqr, base, alt, cert = linear_components(cfg)
        >>> base[1].center.tolist(), alt[1].center.tolist(), cert.goal_radius
        ([1.0, 0.0], [0.0, 0.0], 0.1)
    """
    lqr = DoubleIntegratorLQR(dt=cfg.env.dt, r=cfg.env.r)
    target = list(cfg.base.target)
    base = (lqr.controller(target=target), lqr.value(center=target))
    alt = (lqr.controller(), lqr.value())
    cert = lqr.certificate(w_max=cfg.env.w_max, goal_radius=cfg.env.goal_radius, horizon=cfg.env.horizon + 1)
    return lqr, base, alt, cert


def linear_env(cfg: DictConfig, primer: Transform | None = None) -> EnvBase:
    """The batched noisy double integrator of the config's ``env`` block, seeded, with ``primer`` appended.

    Args:
        cfg (DictConfig): the ``studies/guarantees/conf/verify_guarantees.yaml`` config.
        primer (Transform, optional): Multi-CALF's state primer. Defaults to none.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.load(CONFIG)
        >>> cfg.env.num_envs = 4
        >>> linear_env(cfg).batch_size
        torch.Size([4])
    """
    env = LinearSystemEnv(
        *double_integrator(cfg.env.dt),
        w_max=cfg.env.w_max,
        x0_max=cfg.env.x0_max,
        goal_radius=cfg.env.goal_radius,
        u_max=cfg.env.u_max,
        r=cfg.env.r,
        batch_size=[cfg.env.num_envs],
    )
    transforms = [InitTracker()] + ([primer] if primer is not None else [])
    env = TransformedEnv(env, Compose(*transforms))
    env.set_seed(cfg.env.seed)
    return env


@torch.no_grad()
def linear_rollout(cfg: DictConfig, policy: TensorDictModuleBase, primer: Transform | None = None) -> TensorDictBase:
    """``env.horizon`` steps of ``policy`` on :func:`linear_env` (the rollout stops when every episode is done).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.load(CONFIG)
        >>> alt_actor = linear_components(cfg)[2][0]
        >>> cfg.env.num_envs, cfg.env.horizon = 3, 20
        >>> linear_rollout(cfg, alt_actor).batch_size
        torch.Size([3, 20])
    """
    return linear_env(cfg, primer).rollout(cfg.env.horizon, policy)


def pendulum_rollout(
    cfg: DictConfig, policy: TensorDictModuleBase, goal: BoxGoalDistance, primer: Transform | None = None
) -> TensorDictBase:
    """A deterministic rollout of ``pendulum.horizon`` steps on ``pendulum.num_envs`` ``Pendulum-v1`` envs (the
    200-step limit lifted), with the goal distance (a clone of ``goal``) and ``primer`` appended.

    Args:
        cfg (DictConfig): the ``studies/guarantees/conf/verify_guarantees.yaml`` config (``pendulum``).
        policy (TensorDictModuleBase): the policy.
        goal (BoxGoalDistance): the goal box's distance transform.
        primer (Transform, optional): Multi-CALF's state primer. Defaults to none.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.load(CONFIG)
        >>> cfg.pendulum.num_envs, cfg.pendulum.horizon = 2, 5
        >>> goal = BoxGoalDistance(list(cfg.pendulum.goal_center), list(cfg.pendulum.goal_half_widths))
        >>> ro = pendulum_rollout(cfg, EnergySwingUpController(), goal)
        >>> ro.batch_size, ro["next", "goal_distance"].shape
        (torch.Size([2, 5]), torch.Size([2, 5, 1]))
    """
    pc = cfg.pendulum
    extra = [goal.clone()] + ([primer] if primer is not None else [])
    env = make_gym_env(
        "Pendulum-v1",
        num_envs=pc.num_envs,
        batch_mode="vector",
        max_episode_steps=pc.horizon,
        seed=pc.seed,
        extra_transforms=extra,
        gym_kwargs={"max_episode_steps": pc.horizon},
    )
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        ro = env.rollout(pc.horizon, policy, break_when_any_done=False)
    env.close()
    return ro


def d_max_guarded(cfg: DictConfig, A: torch.Tensor, B: torch.Tensor, K: torch.Tensor, x0: torch.Tensor) -> torch.Tensor:
    """Theorem 2's d_max per episode when the base may act only where ``V_b(x) >= V_b(x0)``.

    ``V_b(x) >= V_b(x0)`` means ``|x - c| <= |x0 - c|``; one base step from there lands within
    ``|A - BK| |x0 - c| + |A c| + w_bar`` of the origin (``w_bar = sqrt(2) w_max``, the noise's norm bound).

    Args:
        cfg (DictConfig): the ``studies/guarantees/conf/verify_guarantees.yaml`` config (``base.target``, ``env.w_max``,
            ``env.goal_radius``).
        A (torch.Tensor): the system matrix.
        B (torch.Tensor): the input matrix.
        K (torch.Tensor): the LQR gain.
        x0 (torch.Tensor): the initial states, ``[N, 2]``.

    Returns:
        ``[N]`` float64: the larger of the initial goal distance and the reach of one guarded base step.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> cfg = OmegaConf.create({"base": {"target": [0.0, 0.0]}, "env": {"w_max": 0.0, "goal_radius": 0.1}})
        >>> eye = torch.eye(2)
        >>> d_max_guarded(cfg, eye, eye, eye, torch.tensor([[0.5, 0.0], [0.0, 0.05]])).tolist()  # A - BK = 0
        [0.4, 0.0]
    """
    A, B, K = (m.double() for m in (A, B, K))
    c = torch.tensor(list(cfg.base.target), dtype=torch.float64)
    rho0 = (x0.double() - c).norm(dim=-1)
    w_bar = (2**0.5) * cfg.env.w_max
    reach = torch.linalg.matrix_norm(A - B @ K, ord=2) * rho0 + (A @ c).norm() + w_bar
    d_tbar = (reach - cfg.env.goal_radius).clamp_min(0.0)
    d0 = (x0.double().norm(dim=-1) - cfg.env.goal_radius).clamp_min(0.0)
    return torch.maximum(d0, d_tbar)


def scalar_summaries(results: dict[str, dict[str, Any]]) -> dict[str, dict[str, Any]]:
    """The per-policy summaries without their per-episode lists (those stay out of ``report.json``).

    Examples:
        >>> scalar_summaries({"alt": {"policy": "alt", "rate": 1.0, "max_distance": [0.1, 0.2]}})
        {'alt': {'policy': 'alt', 'rate': 1.0}}
    """
    return {k: {kk: vv for kk, vv in v.items() if not isinstance(vv, list)} for k, v in results.items()}


def goal_summary(
    name: str, ro: TensorDictBase, cfg: DictConfig, relax: RelaxSchedule | None = None
) -> tuple[dict[str, Any], torch.Tensor]:
    """One policy's goal-reaching rate (with its Clopper-Pearson interval), distances and reaching times; with
    ``relax`` (a Multi-CALF run) also its base-action counts and last base steps.

    Args:
        name (str): the policy's name in the report.
        ro (TensorDictBase): its rollout, with ``goal_distance`` (and ``("multicalf", "use_base")`` for Multi-CALF).
        cfg (DictConfig): the ``verify_guarantees.yaml`` config (``check.level``, ``check.d_star``).
        relax (RelaxSchedule, optional): Multi-CALF's schedule. Defaults to none (a single policy).

    Returns:
        ``(summary, d)``: the summary, and the goal distances ``[N, T + 1]`` (steps ``0..T``).

    Examples:
        >>> from omegaconf import OmegaConf
        >>> from tensordict import TensorDict
        >>> d = torch.tensor([[0.3, 0.1, 0.0, 0.0], [0.5, 0.4, 0.3, 0.2]]).unsqueeze(-1)  # t = 0..3
        >>> ro = TensorDict({"goal_distance": d[:, :-1], "next": {"goal_distance": d[:, 1:]}}, batch_size=[2, 3])
        >>> cfg = OmegaConf.create({"check": {"level": 0.95, "d_star": 0.15}})
        >>> summary, dist = goal_summary("alt", ro, cfg)
        >>> summary["reached_G"], summary["rate"], summary["reaching_time_d_star"], dist.shape
        (1, 0.5, [1, -1], torch.Size([2, 4]))
    """
    d = torch.cat([ro["goal_distance"], ro["next", "goal_distance"][:, -1:]], 1).squeeze(-1)  # t = 0..T
    in_g = reaching_times(d, 0.0)
    reached = int((in_g >= 0).sum())
    lo, hi = clopper_pearson(reached, d.shape[0], level=cfg.check.level)
    out = {
        "policy": name,
        "episodes": d.shape[0],
        "reached_G": reached,
        "rate": reached / d.shape[0],
        "ci_low": lo,
        "ci_high": hi,
        "max_distance_mean": float(d.amax(1).mean()),
        "reaching_time_d_star": reaching_times(d, cfg.check.d_star).tolist(),
        "max_distance": d.amax(1).tolist(),
    }
    if relax is not None:
        use = ro["multicalf", "use_base"].squeeze(-1)
        counts = use.sum(1)
        last = torch.where(use, torch.arange(use.shape[1]), torch.full_like(use, -1, dtype=torch.long)).amax(1)
        out.update(
            base_count_mean=float(counts.double().mean()),
            base_count_max=int(counts.max()),
            base_count_p99=float(torch.quantile(counts.double(), 0.99)),
            relax_total=relax.total(),
            last_base_step_max=int(last.max()),
            last_base_step=last.tolist(),
            last_base_step_mean=float(last[last >= 0].double().mean()) if (last >= 0).any() else -1.0,
            base_count=counts.tolist(),
        )
    return out, d


class AntiSwingController(EnergySwingUpController):
    """Pumps energy away from upright: the opposite of the swing-up law, never catching (a stress-case base).

    Examples:
        >>> ctrl = AntiSwingController(gain=2.0)
        >>> ctrl.torque(torch.tensor([[-1.0, 0.0, 1.0]])).tolist()  # hanging, swinging: pump on
        [[-2.0]]
    """

    def torque(self, obs: torch.Tensor) -> torch.Tensor:
        torque = self.gain * torch.sign(obs[..., 2:3] * self.energy(obs) + 1e-6)
        return torque.clamp(-self.max_torque, self.max_torque)


class NegatedValue(TensorDictModuleBase):
    """A value module with its output negated: the stress-case base's critic, which reports progress away from the
    goal as the alternative's value reports progress towards it.

    Args:
        value (TensorDictModuleBase): the value module; its first out key is negated.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_multicalf.testing import LinearValue
        >>> td = TensorDict({"observation": torch.tensor([[1.0, 2.0]])}, batch_size=[1])
        >>> NegatedValue(LinearValue([1.0, 1.0]))(td)["state_value"].tolist()
        [[-3.0]]
    """

    def __init__(self, value: TensorDictModuleBase) -> None:
        super().__init__()
        self.value = value
        self.in_keys = list(value.in_keys)
        self.out_keys = list(value.out_keys)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict = self.value(tensordict)
        tensordict.set(self.out_keys[0], -tensordict.get(self.out_keys[0]))
        return tensordict


def guarded_multicalf(cfg: DictConfig, base: Policy, alt: Policy, relax: RelaxSchedule, guard: bool) -> MultiCALFModule:
    """The Multi-CALF policy of ``base`` and ``alt`` (each ``(actor, critic)``) with the config's rule options,
    ``relax`` and ``monotone_guard=guard``.

    Examples:
        >>> import torchrl_multicalf
        >>> from omegaconf import OmegaConf
        >>> from torchrl_multicalf import GeometricRelax
        >>> cfg = OmegaConf.load(CONFIG)
        >>> _, base, alt, _ = linear_components(cfg)
        >>> policy = guarded_multicalf(cfg, base, alt, GeometricRelax(0.8, 0.9), True)
        >>> policy.rule.options.monotone_guard, policy.relax.total()
        (True, 8.000000000000002)
    """
    options = MultiCALFOptions.from_mapping(cfg.multicalf).replace(relax=relax, monotone_guard=guard)
    return MultiCALFModule(*base, *alt, options=options)


def pendulum_bases(cfg: DictConfig, root: str | os.PathLike) -> dict[str, Policy]:
    """The base policies named in ``pendulum.bases``, each as ``(actor, critic)``: ``"TD3"`` (the checkpoint
    ``pendulum.td3``, its twin critics reduced by ``pendulum.td3_reduce``) and ``"bad"`` (:class:`AntiSwingController`
    with the negated value of ``pendulum.value``).

    Args:
        cfg (DictConfig): the ``studies/guarantees/conf/verify_guarantees.yaml`` config.
        root (path-like): the folder the config's relative paths start at (the launch folder); ``shipped:FILE``
            names a shipped checkpoint from anywhere.

    Raises:
        ValueError: an unknown or no base.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> root = Path(CONFIG).parents[3]   # the repository
        >>> cfg = OmegaConf.load(CONFIG)
        >>> cfg.pendulum.bases = ["bad"]
        >>> bases = pendulum_bases(cfg, root)
        >>> list(bases), type(bases["bad"][0]).__name__
        (['bad'], 'AntiSwingController')
    """
    pc = cfg.pendulum
    root = Path(root)
    bases: dict[str, Policy] = {}
    for name in pc.bases:
        if name == "td3":
            with config_key("pendulum.td3_reduce", "reduce"):
                bases["TD3"] = load_td3(resolve(pc.td3, root), reduce=pc.td3_reduce)
        elif name == "bad":
            bases["bad"] = (AntiSwingController(gain=pc.base_gain), NegatedValue(load_value(resolve(pc.value, root))))
        else:
            raise ValueError(f"pendulum.bases: expected entries from ['td3', 'bad']; got {name!r}.")
    if not bases:
        raise ValueError("pendulum.bases: expected at least one of ['td3', 'bad']; got an empty list.")
    return bases
