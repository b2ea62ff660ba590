"""Evaluate the base alone, the alternative alone and Multi-CALF on the same episodes; write the paper's Table 1.

Run ``python scripts/evaluate.py`` (shipped Hopper-v5 checkpoints: TD3 base, PPO alternative, 30 episodes each,
1000 steps). Any two checkpoints of ``scripts/train_td3.py`` / ``scripts/train_ppo.py`` can be combined, in either
role: ``python scripts/evaluate.py agents.base=A.pt agents.alt=B.pt`` (``agents.swap=true`` exchanges the roles).
Every policy runs on a batched env seeded identically, so episode ``i`` starts from the same
state for all three; actors are deterministic and the acceptance coin is seeded. The output ends with a
recommendation: the paired gain or loss of Multi-CALF against each component with its bootstrap CI and sign-flip
p-value, whether combining pays against the better one (CI above 0 and p below 1 - ``stats.level``), costs (CI below
0 and p below it), is inconclusive, or rests on too few episodes for any verdict (fewer than 6 pairs at the 95%
level), with how many episodes would resolve the observed spread, and the base actions spent against the budget
``relax.total()``. With ``cache.dir`` set, a single policy's episodes are stored there (keyed by
the checkpoint's SHA-256 and the env settings) and reused by later jobs, e.g. across the cells of a sweep over pairs.

Outputs, in the run folder: ``results.{md,csv,json}``, ``returns.png``, ``base_fraction.png`` (fraction of base
actions against the step index, beside ``rho_t``), ``base_count.png`` (base actions per episode
against ``relax.total()``) and ``policy_states.png`` (which policy acted in which states).
"""

from __future__ import annotations

import csv
import hashlib
import json
import logging
import os
import tempfile
from pathlib import Path

import hydra
import torch
import tqdm
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig
from torchrl.envs import (
    Compose,
    EnvBase,
    ExplorationType,
    InitTracker,
    RewardSum,
    StepCounter,
    TransformedEnv,
    set_exploration_type,
)

from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.agents.checkpoint import sha256_of
from torchrl_multicalf.agents.loaders import agent_algo, load_agent
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.experiments.cli import config_key, report_errors
from torchrl_multicalf.experiments.evaluation import first_episode_falls, first_episode_mask, first_episode_stats
from torchrl_multicalf.experiments.pair_map import verdict
from torchrl_multicalf.experiments.stats import (
    bootstrap_ci,
    format_p,
    min_pairs,
    paired_sign_flip_test,
    pairs_to_resolve,
)
from torchrl_multicalf.experiments.training import resolve_path
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

REPO_ROOT = Path(__file__).resolve().parents[1]  # config paths are relative to it
log = logging.getLogger(__name__)  # Hydra writes it to the console and to the job's evaluate.log


def make_env(cfg: DictConfig, primer) -> EnvBase:
    extra = [primer] if primer is not None else []
    if cfg.env.name == "mock":
        lengths = [cfg.env.max_episode_steps - (i % 3) for i in range(cfg.env.num_envs)]
        return TransformedEnv(MockEnv(lengths), Compose(StepCounter(), InitTracker(), RewardSum(), *extra))
    return make_gym_env(
        cfg.env.name,
        num_envs=cfg.env.num_envs,
        batch_mode=cfg.env.batch_mode,
        max_episode_steps=cfg.env.max_episode_steps,
        seed=cfg.env.seed,
        extra_transforms=extra,
    )


def repo_relative(path: Path) -> str:
    """``path`` relative to the repository when inside it (results files must not hold this machine's paths)."""
    resolved = path.resolve()
    return resolved.relative_to(REPO_ROOT).as_posix() if resolved.is_relative_to(REPO_ROOT) else str(path)


def agent_paths(cfg: DictConfig) -> tuple[Path, Path]:
    """The base's and the alternative's checkpoint paths (``agents.swap`` exchanges them)."""
    base, alt = (resolve_path(p, REPO_ROOT) for p in (cfg.agents.base, cfg.agents.alt))
    return (alt, base) if cfg.agents.swap else (base, alt)


def make_agents(cfg: DictConfig):
    if cfg.env.name == "mock":  # base pushes x up (reward +0.5), alternative gives reward 0.2
        base = (ConstantActor([0.5]), LinearValue([0.0, 1.0, 1.0], in_keys=["observation", "action"]))
        alt = (ConstantActor([0.2]), LinearValue([0.1, 0.0], bias=1.0))
        return base, alt
    with config_key("agents.base_reduce", "reduce"):
        return tuple(load_agent(p, reduce=cfg.agents.base_reduce, env_id=cfg.env.name) for p in agent_paths(cfg))


def policy_names(cfg: DictConfig) -> dict[str, str]:
    """Table names: the algorithms (``TD3``, ``PPO``), with the role added when both are the same algorithm."""
    if cfg.env.name == "mock":
        return {"base": "base", "alt": "alternative"}
    base, alt = (agent_algo(p).upper() for p in agent_paths(cfg))
    if base == alt:
        return {"base": f"{base} (base)", "alt": f"{alt} (alternative)"}
    return {"base": base, "alt": alt}


def make_multicalf(cfg: DictConfig, base, alt) -> MultiCALFModule:
    """The Multi-CALF policy of the config's ``multicalf`` block (:meth:`MultiCALFOptions.from_mapping`)."""
    return MultiCALFModule(*base, *alt, options=MultiCALFOptions.from_mapping(cfg.multicalf))


@torch.no_grad()
def run_policy(cfg: DictConfig, policy, primer=None, *, name: str = "policy"):
    """One deterministic batched rollout of ``env.max_episode_steps`` steps, with a progress bar over its steps."""
    env = make_env(cfg, primer)
    steps = cfg.env.max_episode_steps
    with tqdm.tqdm(
        total=steps, desc=f"{name} ({cfg.env.num_envs} episodes)", unit="step", disable=not cfg.output.progress_bar
    ) as bar:
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            rollout = env.rollout(steps, policy, break_when_any_done=False, callback=lambda *_: bar.update())
        bar.update(steps - bar.n)  # the rollout calls back between steps, not after the last one
    env.close()
    return rollout


def episode_results(rollout) -> dict[str, list]:
    """Per-episode ``returns``, ``lengths``, ``falls`` (terminated) and ``finished`` (ended within the rollout) of
    each env's first episode. An unfinished episode's return is a partial sum: the tables leave it out and count it."""
    returns, lengths, finished = first_episode_stats(rollout)
    return {
        "returns": returns.reshape(-1).tolist(),
        "lengths": lengths.reshape(-1).tolist(),
        "falls": first_episode_falls(rollout).reshape(-1).tolist(),
        "finished": finished.reshape(-1).tolist(),
    }


def cache_file(cfg: DictConfig, checkpoint: Path) -> Path:
    """Where ``checkpoint``'s episodes alone are cached: keyed by its SHA-256 and every env setting."""
    key = json.dumps(
        {
            "sha256": sha256_of(checkpoint),
            "env": cfg.env.name,
            "seed": cfg.env.seed,
            "num_envs": cfg.env.num_envs,
            "max_episode_steps": cfg.env.max_episode_steps,
        },
        sort_keys=True,
    )
    return resolve_path(cfg.cache.dir, REPO_ROOT) / f"{hashlib.sha256(key.encode()).hexdigest()[:24]}.json"


def single_policy_results(cfg: DictConfig, policy, checkpoint: Path | None, *, name: str) -> dict[str, list]:
    """A single policy's episodes: from ``cache.dir`` when cached there, else run (and cached, atomically)."""
    if checkpoint is None or cfg.cache.dir is None:
        return episode_results(run_policy(cfg, policy, name=name))
    path = cache_file(cfg, checkpoint)
    if path.is_file():
        cached = json.loads(path.read_text())["episodes"]
        if "finished" in cached:  # a cache written before the flag was kept is run again
            log.info("single-policy episodes of %s read from %s", checkpoint, path)
            return cached
    episodes = episode_results(run_policy(cfg, policy, name=name))
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, suffix=".tmp")
    with os.fdopen(fd, "w") as f:
        json.dump({"checkpoint": str(checkpoint), "episodes": episodes}, f)
    os.replace(tmp, path)  # concurrent jobs may both write: same content, last rename wins
    return episodes


def finished_mask(episodes: dict[str, list]) -> torch.Tensor:
    """Which episodes ended within the rollout (all of them for results written before the flag was kept)."""
    return torch.tensor(episodes.get("finished", [True] * len(episodes["returns"])), dtype=torch.bool)


def summarize(name: str, episodes: dict[str, list], cfg: DictConfig) -> dict:
    """One table row over the episodes that ended within the rollout; ``unfinished`` counts the others."""
    done = finished_mask(episodes)
    if not done.any():
        raise ValueError(
            f"no episode of {name} ended within env.max_episode_steps={cfg.env.max_episode_steps} steps: there is "
            "no return to average; raise env.max_episode_steps."
        )
    returns = torch.tensor(episodes["returns"])[done]
    lo, hi = bootstrap_ci(returns, level=cfg.stats.level, resamples=cfg.stats.bootstrap_resamples, seed=cfg.stats.seed)
    return {
        "policy": name,
        "episodes": int(returns.numel()),
        "unfinished": int((~done).sum()),
        "mean_return": float(returns.mean()),
        "std_return": float(returns.std()) if returns.numel() > 1 else 0.0,
        "ci_low": lo,
        "ci_high": hi,
        "mean_length": float(torch.tensor(episodes["lengths"], dtype=torch.float64)[done].mean()),
        "fall_rate": float(torch.tensor(episodes["falls"], dtype=torch.float64)[done].mean()),
        "returns": [float(r) for r in returns],
    }


def compare(mc: dict[str, list], other: dict[str, list], against: str, cfg: DictConfig) -> dict:
    """Multi-CALF minus one component, paired by episode over the pairs where both episodes ended: mean, bootstrap
    CI, sign-flip p and the verdict (``unfinished_pairs`` counts the pairs left out)."""
    both = finished_mask(mc) & finished_mask(other)
    mc_returns, other_returns = torch.tensor(mc["returns"])[both], torch.tensor(other["returns"])[both]
    diff = mc_returns - other_returns
    lo, hi = bootstrap_ci(diff, level=cfg.stats.level, resamples=cfg.stats.bootstrap_resamples, seed=cfg.stats.seed)
    p_value = paired_sign_flip_test(mc_returns, other_returns)
    alpha = 1 - cfg.stats.level
    return {
        "against": against,
        "pairs": int(diff.numel()),
        "unfinished_pairs": int((~both).sum()),
        "mean_difference": float(diff.mean()),
        "ci_low": lo,
        "ci_high": hi,
        "p_value": p_value,
        "verdict": verdict(lo, hi, p_value, int(diff.numel()), alpha=alpha),
        "min_pairs": min_pairs(alpha),
        "episodes_to_resolve": pairs_to_resolve(diff, alpha=alpha),
    }


def recommendation(best: dict, extra: dict) -> str:
    """The verdict against the better component as a sentence: CI and sign-flip test, and the sample it needs.

    Examples:
        >>> best = {"against": "TD3", "verdict": "too few episodes", "mean_difference": -20.0, "ci_low": -35.0,
        ...         "ci_high": -6.0, "p_value": 0.125, "pairs": 4, "min_pairs": 6, "episodes_to_resolve": 9}
        >>> print(recommendation(best, {"level": 0.95, "base_count_mean": 2.0, "relax_total": 80.0}))
        Recommendation: against the better component (TD3), **too few episodes for a verdict** (n = 4; at least 6 \
needed for p < 0.05): -20.0 per episode, 95% CI [-35.0, -6.0], sign-flip p = 0.1250; about 9 episodes would \
resolve the observed spread (env.num_envs=9). It spent 2.0 base actions per episode of a budget of 80.0.
    """
    alpha = f"{1 - extra['level']:.2g}"
    sentence = {
        "pays": f"combining **pays**: the CI of the gain lies above 0 and the sign-flip test gives p < {alpha}",
        "costs": (
            f"combining **costs**: the CI of the difference lies below 0 and the sign-flip test gives p < {alpha}"
        ),
        "inconclusive": (
            f"**inconclusive**: the CI of the difference contains 0 or the sign-flip test gives p >= {alpha}"
        ),
        "too few episodes": f"**too few episodes for a verdict** (n = {best['pairs']}; at least {best['min_pairs']} "
        f"needed for p < {alpha})",
    }[best["verdict"]]
    text = (
        f"Recommendation: against the better component ({best['against']}), {sentence}: "
        f"{best['mean_difference']:+.1f} per episode, {round(100 * extra['level'])}% CI "
        f"[{best['ci_low']:+.1f}, {best['ci_high']:+.1f}], sign-flip p = {format_p(best['p_value'])}"
    )
    if best["verdict"] in ("inconclusive", "too few episodes"):
        needed = best.get("episodes_to_resolve")
        text += (
            f"; about {needed} episodes would resolve the observed spread (env.num_envs={needed})"
            if needed is not None
            else "; the mean difference is 0: no number of episodes resolves it"
        )
    return (
        f"{text}. It spent {extra['base_count_mean']:.1f} base actions per episode of a budget of "
        f"{extra['relax_total']:.1f}."
    )


def write_tables(out: Path, rows: list[dict], comparisons: list[dict], extra: dict) -> str:
    level = round(100 * extra["level"])
    lines = [
        f"| policy | mean return | std | {level}% bootstrap CI | mean episode length | falls | episodes |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['policy']} | {r['mean_return']:.1f} | {r['std_return']:.1f} | "
            f"[{r['ci_low']:.1f}, {r['ci_high']:.1f}] | {r['mean_length']:.1f} | {r['fall_rate']:.0%} | "
            f"{r['episodes']} |"
        )
    unfinished = [f"{r['policy']} {r['unfinished']}" for r in rows if r.get("unfinished")]
    if unfinished:
        lines += [
            "",
            f"Unfinished episodes (not ended within the rollout of {extra['max_episode_steps']} steps; left out of the "
            f"means above and of the paired comparisons below): {', '.join(unfinished)}.",
        ]
    lines.append("")
    for c in comparisons:
        lines.append(
            f"Paired comparison (same initial states): Multi-CALF - {c['against']} = {c['mean_difference']:.1f} "
            f"per episode, {level}% bootstrap CI [{c['ci_low']:.1f}, {c['ci_high']:.1f}] "
            f"(half-width {(c['ci_high'] - c['ci_low']) / 2:.1f}), sign-flip permutation p = {format_p(c['p_value'])} "
            f"({c['pairs']} pairs)."
        )
    lines += [
        "",
        f"Multi-CALF base actions per episode: mean {extra['base_count_mean']:.2f}, max {extra['base_count_max']}, "
        f"bound relax.total() = {extra['relax_total']:.2f}.",
    ]
    if comparisons:
        lines += ["", recommendation(comparisons[0], extra)]
    md = "\n".join(lines) + "\n"
    (out / "results.md").write_text(md)
    with open(out / "results.csv", "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=[k for k in rows[0] if k != "returns"])
        writer.writeheader()
        for r in rows:
            writer.writerow({k: v for k, v in r.items() if k != "returns"})
    comparison = comparisons[0] if comparisons else None
    payload = {"rows": rows, "comparison": comparison, "comparisons": comparisons, **extra}
    (out / "results.json").write_text(json.dumps(payload, indent=2))
    return md


def write_figures(
    out: Path, rows: list[dict], use_base: torch.Tensor, alive: torch.Tensor, counts, relax, observations: torch.Tensor
) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for i, r in enumerate(rows):
        ys = r["returns"]
        ax.scatter([i + 0.08 * (j % 5 - 2) for j in range(len(ys))], ys, s=12, alpha=0.7)
        ax.errorbar(
            i + 0.3,
            r["mean_return"],
            yerr=[[r["mean_return"] - r["ci_low"]], [r["ci_high"] - r["mean_return"]]],
            fmt="ks",
            capsize=3,
        )
    ax.set_xticks(range(len(rows)), [r["policy"] for r in rows])
    ax.set_ylabel("episode return")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "returns.png", dpi=120)
    plt.close(fig)

    alive_n = alive.sum(0).clamp_min(1)
    frac = (use_base & alive).sum(0) / alive_n
    steps = torch.arange(frac.numel())
    fig, ax = plt.subplots(figsize=(6, 3.5))
    ax.plot(steps, frac, lw=1, label="fraction of base actions (episodes alive at t)")
    ax.plot(steps, relax(steps).flatten(), "--", label=r"$\rho_t$")
    ax.set_xlabel("step t")
    ax.set_ylabel("probability")
    ax.set_yscale("symlog", linthresh=1e-3)
    ax.legend()
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "base_fraction.png", dpi=120)
    plt.close(fig)

    obs = observations.reshape(-1, observations.shape[-1])
    mask = alive.reshape(-1)
    used = use_base.reshape(-1)
    fig, ax = plt.subplots(figsize=(5, 4))
    for sel, label, kw in (
        (mask & ~used, "alternative acted", {"s": 2, "alpha": 0.2}),
        (mask & used, "base acted", {"s": 8, "alpha": 0.9}),
    ):
        ax.scatter(obs[sel, 0], obs[sel, 1], label=label, **kw)
    ax.set_xlabel("observation[0]")
    ax.set_ylabel("observation[1]")
    ax.set_title("Multi-CALF: which policy acted where")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "policy_states.png", dpi=120)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(5, 3.5))
    ax.hist(counts.tolist(), bins=max(5, int(counts.max()) + 1), alpha=0.8)
    ax.axvline(relax.total(), color="r", ls="--", label=f"relax.total() = {relax.total():.1f}")
    ax.axvline(float(counts.float().mean()), color="k", ls=":", label=f"mean = {float(counts.float().mean()):.1f}")
    ax.set_xlabel("base actions per episode")
    ax.set_ylabel("episodes")
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "base_count.png", dpi=120)
    plt.close(fig)


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
@report_errors("evaluation")
def main(cfg: DictConfig) -> dict:
    hydra_cfg = HydraConfig.get()
    out = Path(cfg.output.dir) if cfg.output.dir else Path(hydra_cfg.runtime.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    overrides = " ".join(hydra_cfg.overrides.task) or "(none)"
    try:
        return evaluate(cfg, out, overrides=overrides)
    except Exception as err:  # recorded for scripts/aggregate.py; report_errors logs it
        (out / "error.txt").write_text(f"{type(err).__name__}: {err}\n")
        raise


def start_line(cfg: DictConfig, names: dict[str, str], files: dict[str, Path | None], out: Path) -> str:
    """What the run will do, printed before it starts: the policies, the episodes and where the results go."""
    roles = {"base": "base", "alt": "alternative"}
    policies = []
    for k in ("base", "alt"):
        if k in cfg.policies:
            about = [roles[k]] if names[k] != roles[k] else []
            about += [repo_relative(path)] if (path := files[k]) is not None else []
            policies.append(f"{names[k]} ({', '.join(about)})" if about else names[k])
    policies.append("Multi-CALF")
    return (
        f"evaluating {', '.join(policies)} on {cfg.env.num_envs} episodes each of at most {cfg.env.max_episode_steps} "
        f"steps ({cfg.env.name}, env.seed={cfg.env.seed}; fewer with env.num_envs=N); results go to {out}"
    )


def evaluate(cfg: DictConfig, out: Path, *, overrides: str = "(none)") -> dict:
    torch.set_num_threads(cfg.num_threads)
    base, alt = make_agents(cfg)
    multicalf = make_multicalf(cfg, base, alt)
    names = policy_names(cfg)
    files: dict[str, Path | None] = {"base": None, "alt": None}
    if cfg.env.name != "mock":
        files["base"], files["alt"] = agent_paths(cfg)

    unknown = set(cfg.policies) - {"base", "alt", "multicalf"}
    if unknown or "multicalf" not in cfg.policies:
        raise ValueError(
            f"policies must be a subset of [base, alt, multicalf] that includes multicalf; got {list(cfg.policies)}."
        )
    log.info(start_line(cfg, names, files, out))
    rows, episodes_of = [], {}
    for key, agent in (("base", base), ("alt", alt)):
        if key in cfg.policies:
            episodes_of[names[key]] = single_policy_results(cfg, agent[0], files[key], name=names[key])
            rows.append(summarize(names[key], episodes_of[names[key]], cfg))
    mc_rollout = run_policy(cfg, multicalf, multicalf.make_tensordict_primer(), name="Multi-CALF")
    mc_episodes = episode_results(mc_rollout)
    rows.append(summarize("Multi-CALF", mc_episodes, cfg))

    singles = sorted(rows[:-1], key=lambda r: -r["mean_return"])  # the better component first
    comparisons = [compare(mc_episodes, episodes_of[r["policy"]], r["policy"], cfg) for r in singles]
    alive = first_episode_mask(mc_rollout["next", "done"]).squeeze(-1).reshape(-1, mc_rollout.shape[-1])
    use_base = mc_rollout["multicalf", "use_base"].squeeze(-1).reshape(-1, mc_rollout.shape[-1])
    counts = (use_base & alive).sum(-1)
    extra = {
        "level": cfg.stats.level,
        "max_episode_steps": cfg.env.max_episode_steps,
        "base_count_mean": float(counts.float().mean()),
        "base_count_max": int(counts.max()),
        "base_count_per_episode": counts.tolist(),
        "last_base_step": [int(torch.nonzero(r).max()) if r.any() else -1 for r in (use_base & alive)],
        "relax_total": multicalf.relax.total(),
        "pair": {
            "base": repo_relative(files["base"]) if files["base"] else names["base"],
            "alt": repo_relative(files["alt"]) if files["alt"] else names["alt"],
            "base_policy": names["base"],
            "alt_policy": names["alt"],
        },
        "config": {"env": cfg.env.name, "seed": cfg.env.seed, **{k: cfg.multicalf[k] for k in cfg.multicalf}},
    }
    md = write_tables(out, rows, comparisons, extra)
    if cfg.output.figures:
        observations = mc_rollout["observation"].reshape(-1, mc_rollout.shape[-1], mc_rollout["observation"].shape[-1])
        write_figures(out, rows, use_base, alive, counts, multicalf.relax, observations)
    log.info("overrides: %s; results in %s\n%s", overrides, out, md)
    return {"rows": rows, "comparison": comparisons[0] if comparisons else None, "comparisons": comparisons, **extra}


if __name__ == "__main__":
    main()
