"""Check the paper's guarantees against observed runs on a linear system with bounded noise.

``x' = A x + B u + w`` (a double integrator, ``|w|_inf <= w_max``), goal set ``G = {|x| <= r_G}``.
The alternative is LQR, whose goal-reaching certificate ``beta(d, t)`` (and so ``tau_f`` and
Theorem 2's overshoot bound ``delta``) is computed in closed form
(:class:`~torchrl_multicalf.controllers.lqr_certificate.LQRCertificate`). The base is an LQR controller steering to
a wrong point ``c`` with critic ``-(x-c)'P(x-c)``, so it keeps looking better to the rule while it
pulls away from G: a stress case. Runs base alone, alternative alone, and Multi-CALF with
``monotone_guard`` off and on, over ``env.num_envs`` episodes, and writes ``report.md``,
``report.json`` and figures. Run ``python scripts/verify_guarantees.py``.

``task=pendulum`` runs ``Pendulum-v1`` instead: the alternative is the energy swing-up controller
with its fitted value (``scripts/fit_value.py``) and the goal set a box around upright. Two bases
(``pendulum.bases``): the shipped TD3 agent trained briefly on the task with the project's own
builder (its critic the min of its twin Q-functions at its own action), and, as a stress case, a
deliberately bad controller that pumps energy *away* from upright while its critic (the negated
alternative value) reports progress. No closed-form ``tau_f`` exists there; the report gives the
goal-reaching rates, base-action counts, observed reaching times and the 200-step returns.
"""

from __future__ import annotations

import json
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, ExplorationType, InitTracker, TransformedEnv, set_exploration_type

from torchrl_multicalf import GeometricRelax, MultiCALFModule
from torchrl_multicalf.agents.loaders import load_td3, load_value
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.experiments.cli import config_key, report_errors
from torchrl_multicalf.experiments.double_integrator_lqr import DoubleIntegratorLQR
from torchrl_multicalf.experiments.goal_distance import BoxGoalDistance
from torchrl_multicalf.experiments.guarantees import reaching_times
from torchrl_multicalf.experiments.linear_system import LinearSystemEnv, double_integrator
from torchrl_multicalf.experiments.stats import clopper_pearson
from torchrl_multicalf.modules.options import MultiCALFOptions

REPO_ROOT = Path(__file__).resolve().parents[1]  # config paths are relative to it


def build(cfg: DictConfig):
    """The LQR design, the base (LQR steering to ``base.target``, with its cost-to-go), the alternative (LQR to the
    origin) and the alternative's certificate."""
    lqr = DoubleIntegratorLQR(dt=cfg.env.dt, r=cfg.env.r)
    target = list(cfg.base.target)
    base = (lqr.controller(target=target), lqr.value(center=target))
    alt = (lqr.controller(), lqr.value())
    cert = lqr.certificate(w_max=cfg.env.w_max, goal_radius=cfg.env.goal_radius, horizon=cfg.env.horizon + 1)
    return lqr, base, alt, cert


def make_env(cfg: DictConfig, primer=None):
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
def run(cfg: DictConfig, policy, primer=None):
    return make_env(cfg, primer).rollout(cfg.env.horizon, policy)


def d_max_guarded(cfg, A, B, K, x0: torch.Tensor) -> torch.Tensor:
    """Theorem 2's d_max per episode when the base may act only where V_b(x) >= V_b(x0).

    V_b(x) >= V_b(x0) means |x - c| <= |x0 - c|; one base step from there lands within
    |(A - BK)| |x0 - c| + |A c| + w_bar of the origin.
    """
    A, B, K = (m.double() for m in (A, B, K))
    c = torch.tensor(list(cfg.base.target), dtype=torch.float64)
    rho0 = (x0.double() - c).norm(dim=-1)
    w_bar = (2**0.5) * cfg.env.w_max
    reach = torch.linalg.matrix_norm(A - B @ K, ord=2) * rho0 + (A @ c).norm() + w_bar
    d_tbar = (reach - cfg.env.goal_radius).clamp_min(0.0)
    d0 = (x0.double().norm(dim=-1) - cfg.env.goal_radius).clamp_min(0.0)
    return torch.maximum(d0, d_tbar)


def scalar_summaries(results: dict) -> dict:
    """The per-policy summaries without their per-episode lists (those stay out of report.json)."""
    return {k: {kk: vv for kk, vv in v.items() if not isinstance(vv, list)} for k, v in results.items()}


def summarize(name, ro, cfg, relax=None):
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


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def plot_goal_distance(path: Path, d: torch.Tensor, use: torch.Tensor, xlim: int, title: str = "") -> None:
    """Goal distance over time of the first 6 episodes, a red dot wherever the base acted."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for i in range(min(6, d.shape[0])):
        t = torch.arange(d.shape[1] - 1)
        ax.plot(t, d[i, :-1], lw=0.8, color="C0", alpha=0.7)
        ax.scatter(t[use[i]], d[i, :-1][use[i]], s=6, color="C3", zorder=3)
    ax.scatter([], [], s=6, color="C3", label="base acted")
    ax.plot([], [], color="C0", label="goal distance (6 episodes)")
    ax.set_xlim(0, xlim)
    ax.set_xlabel("step")
    ax.set_ylabel(r"$d_G(s_t)$")
    ax.set_title(title, fontsize=9)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def plot_base_count(path: Path, counts: list, relax, label: str) -> None:
    """Histogram of the base actions per episode against ``relax.total()``."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.hist(counts, bins=30, alpha=0.8)
    ax.axvline(relax.total(), color="r", ls="--", label=f"relax.total() = {relax.total():.0f}")
    ax.set_xlabel(f"base actions per episode ({label})")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_figures(out: Path, cfg, results, distances, use_guarded, cdf_rows, relax):
    plot_goal_distance(out / "goal_distance.png", distances["Multi-CALF (guard on)"], use_guarded, 200)
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(5, 3.5))
    ms = [r["t"] for r in cdf_rows]
    ax.plot(ms, [r["observed"] for r in cdf_rows], "o-", label=r"observed $P(T \leq t\,\tau_f)$")
    ax.plot(ms, [r["bound"] for r in cdf_rows], "s--", label="Corollary 1 lower bound")
    ax.set_xlabel(r"$t$ (multiples of $\tau_f$)")
    ax.set_ylim(0, 1.05)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "reaching_time_cdf.png", dpi=120)
    plt.close(fig)
    plot_base_count(out / "base_count.png", results["Multi-CALF (guard off)"]["base_count"], relax, "guard off")


class _AntiSwing(EnergySwingUpController):
    """Pumps energy away from upright: the opposite of the swing-up law, never catching."""

    def torque(self, obs):
        torque = self.gain * torch.sign(obs[..., 2:3] * self.energy(obs) + 1e-6)
        return torque.clamp(-self.max_torque, self.max_torque)


class _Negated(TensorDictModuleBase):
    def __init__(self, value):
        super().__init__()
        self.value = value
        self.in_keys = list(value.in_keys)
        self.out_keys = list(value.out_keys)

    def forward(self, tensordict):
        tensordict = self.value(tensordict)
        tensordict.set(self.out_keys[0], -tensordict.get(self.out_keys[0]))
        return tensordict


def multicalf(cfg: DictConfig, base, alt, relax, guard: bool) -> MultiCALFModule:
    """The Multi-CALF policy of ``base`` and ``alt`` (each ``(actor, critic)``) with the config's rule options."""
    options = MultiCALFOptions.from_mapping(cfg.multicalf).replace(relax=relax, monotone_guard=guard)
    return MultiCALFModule(*base, *alt, options=options)


def pendulum_bases(cfg: DictConfig, root: Path) -> dict:
    """The base policies named in ``pendulum.bases``, each as ``(actor, critic)``."""
    pc = cfg.pendulum
    bases = {}
    for name in pc.bases:
        if name == "td3":
            with config_key("pendulum.td3_reduce", "reduce"):
                bases["TD3"] = load_td3(root / pc.td3, reduce=pc.td3_reduce)
        elif name == "bad":
            bases["bad"] = (_AntiSwing(gain=pc.base_gain), _Negated(load_value(root / pc.value)))
        else:
            raise ValueError(f"pendulum.bases: expected entries from ['td3', 'bad']; got {name!r}.")
    if not bases:
        raise ValueError("pendulum.bases: expected at least one of ['td3', 'bad']; got an empty list.")
    return bases


def pendulum(cfg: DictConfig, out: Path) -> dict:
    pc = cfg.pendulum
    root = REPO_ROOT
    alt = (EnergySwingUpController(), load_value(root / pc.value))
    relax = GeometricRelax(cfg.multicalf.p_relax, cfg.multicalf.decay)
    goal = BoxGoalDistance(list(pc.goal_center), list(pc.goal_half_widths))
    runs = [("alternative alone", alt[0], None, "")]  # (report name, policy, guard, figure-file suffix)
    for label, base in pendulum_bases(cfg, root).items():
        runs.append((f"{label} base alone", base[0], None, ""))
        for guard in (False, True):
            name = f"Multi-CALF, {label} base (guard {'on' if guard else 'off'})"
            runs.append((name, multicalf(cfg, base, alt, relax, guard), guard, label.lower() + ("_guard" * guard)))
    results = {}
    for name, policy, guard, slug in runs:
        extra = [goal.clone()] if guard is None else [goal.clone(), policy.make_tensordict_primer()]
        env = make_gym_env(
            "Pendulum-v1",
            num_envs=pc.num_envs,
            max_episode_steps=pc.horizon,
            seed=pc.seed,
            extra_transforms=extra,
            gym_kwargs={"max_episode_steps": pc.horizon},
        )
        with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
            ro = env.rollout(pc.horizon, policy, break_when_any_done=False)
        env.close()
        summary, d = summarize(name, ro, cfg, relax if guard is not None else None)
        if guard is not None and cfg.output.figures:
            plot_goal_distance(out / f"goal_distance_{slug}.png", d, ro["multicalf", "use_base"].squeeze(-1), 200, name)
            plot_base_count(out / f"base_count_{slug}.png", summary["base_count"], relax, name)
        # the return over Gymnasium's own 200-step episode, comparable with published Pendulum-v1 scores
        ret = ro["next", "reward"][:, : min(200, pc.horizon)].sum((1, 2)).double()
        summary.update(return_200_mean=float(ret.mean()), return_200_std=float(ret.std()))
        results[name] = summary
    report = {
        "task": "pendulum",
        "relax_total": relax.total(),
        "results": scalar_summaries(results),
    }
    for v in report["results"].values():
        times = torch.tensor(results[v["policy"]]["reaching_time_d_star"])
        v["reaching_time_median"] = float(times[times >= 0].double().median()) if (times >= 0).any() else -1.0
        v["reaching_time_max"] = int(times.max())
    (out / "report.json").write_text(json.dumps(report, indent=2))
    lines = [
        "| policy | reached G | rate | 95% Clopper-Pearson | reaching time median / max | base actions mean / max "
        "| return, first 200 steps |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in report["results"].values():
        extra = f"{r['base_count_mean']:.1f} / {r['base_count_max']}" if "base_count_mean" in r else "-"
        lines.append(
            f"| {r['policy']} | {r['reached_G']}/{r['episodes']} | {r['rate']:.3f} | [{r['ci_low']:.3f}, "
            f"{r['ci_high']:.3f}] | {r['reaching_time_median']:.0f} / {r['reaching_time_max']} | {extra} "
            f"| {r['return_200_mean']:.1f} +/- {r['return_200_std']:.1f} |"
        )
    md = "\n".join([*lines, "", f"relax.total() = {relax.total():.1f}"]) + "\n"
    (out / "report.md").write_text(md)
    print(md)
    return report


@hydra.main(config_path="../conf", config_name="verify_guarantees", version_base="1.3")
@report_errors("verification")
def main(cfg: DictConfig) -> dict:
    out = Path(cfg.output.dir) if cfg.output.dir else Path(HydraConfig.get().runtime.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    if cfg.task == "pendulum":
        return pendulum(cfg, out)
    if cfg.task != "linear":
        raise ValueError(f"task must be 'linear' or 'pendulum'; got {cfg.task!r}.")
    lqr, base, alt, cert = build(cfg)
    relax = GeometricRelax(cfg.multicalf.p_relax, cfg.multicalf.decay)
    results, distances = {}, {}
    for name, policy, primer, guard in [
        ("base alone", base[0], None, None),
        ("alternative alone", alt[0], None, None),
        ("Multi-CALF (guard off)", False, True, False),
        ("Multi-CALF (guard on)", False, True, True),
    ]:
        if guard is not None:
            policy = multicalf(cfg, base, alt, relax, guard)
            primer = policy.make_tensordict_primer()
        ro = run(cfg, policy, primer)
        results[name], distances[name] = summarize(name, ro, cfg, relax if guard is not None else None)
        if guard:
            use_guarded = ro["multicalf", "use_base"].squeeze(-1)
            x0 = ro["observation"][:, 0]

    # Theorem 2 / Corollary 1 with the guard on: per-episode d_max, delta and tau_f in closed form
    d_max = d_max_guarded(cfg, lqr.A, lqr.B, lqr.K, x0)
    delta = torch.tensor([float(cert.betas(float(dm)).max()) for dm in d_max])
    tau_f = torch.tensor([cert.tau_f(float(dm), cfg.check.d_star) for dm in d_max])
    guarded = results["Multi-CALF (guard on)"]
    T = torch.tensor(guarded["reaching_time_d_star"])
    ratio = torch.where(T >= 0, T.double() / tau_f.double(), torch.full_like(T, -1, dtype=torch.float64))
    cdf_rows = []
    for m in range(1, cfg.check.multiples + 1):
        observed = float(((ratio >= 0) & (ratio <= m)).double().mean())
        cdf_rows.append(
            {"t": m, "observed": observed, "bound": relax.corollary1_bound(m), "survival": relax.survival(m)}
        )
    # the mechanism behind both bounds, where it is tight: P(no base action from step t on) >= prod_{k>=t}(1 - rho_k)
    last = torch.tensor(results["Multi-CALF (guard off)"]["last_base_step"])
    horizon = cfg.env.horizon
    grid = sorted({0, 1, 2, 5, 10, 20, 50, 100, 200, 300, 500} & set(range(horizon)))
    survival_rows = [
        {"t": t, "observed": float((last < t).double().mean()), "survival": relax.survival(t)} for t in grid
    ]
    max_d = torch.tensor(guarded["max_distance"])
    overshoot = {
        "violations": int((max_d > delta + 1e-5).sum()),
        "max_ratio": float((max_d / delta.clamp_min(1e-12)).max()),
        "mean_ratio": float((max_d / delta.clamp_min(1e-12)).mean()),
        "tau_f_min": int(tau_f.min()),
        "tau_f_max": int(tau_f.max()),
    }
    report = {
        "results": scalar_summaries(results),
        "corollary1": cdf_rows,
        "no_base_after": survival_rows,
        "overshoot": overshoot,
        "relax_total": relax.total(),
    }
    (out / "report.json").write_text(json.dumps(report, indent=2))
    lines = [
        "| policy | reached G | rate | 95% Clopper-Pearson | mean max d_G | base actions mean / p99 / max "
        "| last base step (max) |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in report["results"].values():
        extra = (
            f"{r['base_count_mean']:.1f} / {r['base_count_p99']:.0f} / {r['base_count_max']}"
            if "base_count_mean" in r
            else "-"
        )
        last = str(r.get("last_base_step_max", "-"))
        lines.append(
            f"| {r['policy']} | {r['reached_G']}/{r['episodes']} | {r['rate']:.3f} | "
            f"[{r['ci_low']:.3f}, {r['ci_high']:.3f}] | {r['max_distance_mean']:.3f} | {extra} | {last} |"
        )
    lines += [
        "",
        f"relax.total() = {relax.total():.1f}",
        "",
        "| t | observed P(T <= t tau_f) | prod_{k>=t}(1 - rho_k) | Corollary 1 bound |",
        "|---|---|---|---|",
    ]
    lines += [f"| {r['t']} | {r['observed']:.3f} | {r['survival']:.3f} | {r['bound']:.3f} |" for r in cdf_rows]
    lines += [
        "",
        "| t | observed P(no base action at or after t), guard off | prod_{k>=t}(1 - rho_k) |",
        "|---|---|---|",
    ]
    lines += [f"| {r['t']} | {r['observed']:.3f} | {r['survival']:.3f} |" for r in survival_rows]
    lines += [
        "",
        f"Overshoot (guard on): max_t d_G vs delta(d0): {overshoot['violations']} violations in "
        f"{len(max_d)} episodes; max d/delta = {overshoot['max_ratio']:.3f}, mean {overshoot['mean_ratio']:.3f}; "
        f"tau_f ranges {overshoot['tau_f_min']}..{overshoot['tau_f_max']} steps.",
    ]
    md = "\n".join(lines) + "\n"
    (out / "report.md").write_text(md)
    if cfg.output.figures:
        write_figures(out, cfg, results, distances, use_guarded, cdf_rows, relax)
    print(md)
    return report


if __name__ == "__main__":
    main()
