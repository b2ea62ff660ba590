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
against ``relax.total()``) and ``policy_states.png`` (which policy acted in which states): see
:mod:`torchrl_multicalf.evaluation.paired_comparison`, ``episode_cache`` and ``evaluation_report``.

``python scripts/evaluate.py --render-only RUN_FOLDER [...]`` runs nothing: it writes each folder's tables again from
its ``results.json``, the paired comparisons recomputed from the saved per-episode returns so that their verdicts
follow the current rule (:func:`torchrl_multicalf.evaluation.report.rewrite_tables`).
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from hydra.utils import get_original_cwd
from omegaconf import DictConfig
from torchrl.envs import Compose, EnvBase, InitTracker, RewardSum, StepCounter, TransformedEnv

from torchrl_multicalf import MultiCALFModule
from torchrl_multicalf.agents.components import Component, load_component
from torchrl_multicalf.agents.value_fit import fit_value
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.cli import ConfigError, config_key, report_errors
from torchrl_multicalf.envs import GoalFlag, make_gym_env
from torchrl_multicalf.evaluation.episode_cache import cache_file, cached_episodes
from torchrl_multicalf.evaluation.episodes import (
    base_action_stats,
    deterministic_rollout,
    episode_results,
    first_episode_mask,
)
from torchrl_multicalf.evaluation.paired_comparison import paired_comparison, summarize_policy
from torchrl_multicalf.evaluation.report import rewrite_tables, start_line, write_figures, write_tables
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv
from torchrl_multicalf.training.helpers import repo_relative, resolve_path

REPO_ROOT = Path(__file__).resolve().parents[1]  # the tables name shipped files relative to it
log = logging.getLogger(__name__)  # Hydra writes it to the console and to the job's evaluate.log


def make_env(cfg: DictConfig, primer) -> EnvBase:
    extra = [primer] if primer is not None else []
    if cfg.env.goal_box is not None:  # the goal flag first: a goal-locked policy reads it
        with config_key("env.goal_box", "box"):
            extra.insert(0, GoalFlag(box=tuple(tuple(float(v) for v in side) for side in cfg.env.goal_box)))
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


def load_components(cfg: DictConfig) -> dict[str, Component]:
    """The base and the alternative (``agents.swap`` exchanges them): this package's checkpoints, SB3 zips or
    ``controller:NAME`` (with ``agents.base_value`` / ``agents.alt_value``, or fitted on the spot); relative paths
    start at the folder the user launched from."""
    if cfg.env.name == "mock":  # base pushes x up (reward +0.5), alternative gives reward 0.2
        base = Component(
            ConstantActor([0.5]), LinearValue([0.0, 1.0, 1.0], in_keys=["observation", "action"]), "td3", "base", None
        )
        alt = Component(ConstantActor([0.2]), LinearValue([0.1, 0.0], bias=1.0), "ppo", "alternative", None)
        return {"base": base, "alt": alt}
    specs = {"base": (cfg.agents.base, cfg.agents.base_value), "alt": (cfg.agents.alt, cfg.agents.alt_value)}
    if cfg.agents.swap:
        specs = {"base": specs["alt"], "alt": specs["base"]}
    out = {}
    for role, (spec, value) in specs.items():
        with config_key(f"agents.{role}", "spec"), config_key("agents.base_reduce", "reduce"):
            out[role] = load_component(
                spec, root=launch_folder(), value=value, env_id=cfg.env.name, reduce=cfg.agents.base_reduce
            )
        if out[role].value is None:  # a controller without a value file: fit it on its own returns, here
            out[role].value = fit_controller_value(cfg, out[role])
    if out["base"].name == out["alt"].name:
        out["base"].name, out["alt"].name = f"{out['base'].name} (base)", f"{out['alt'].name} (alternative)"
    return out


def launch_folder() -> Path:
    """The folder the user launched from (Hydra's original working directory; the current one outside Hydra)."""
    try:
        return Path(get_original_cwd())
    except ValueError:  # not inside a Hydra app (e.g. evaluate() called from a test)
        return Path.cwd()


def fit_controller_value(cfg: DictConfig, component: Component):
    """A controller's value, fitted on its own returns on this env (``agents.value_gamma``: the base critic's
    discount; ``agents.value_rounds`` rollouts of ``env.num_envs`` episodes)."""
    log.info(
        "fitting %s's value on its own returns (gamma %s, %d x %d episodes of %s)",
        component.name,
        cfg.agents.value_gamma,
        cfg.agents.value_rounds,
        cfg.env.num_envs,
        cfg.env.name,
    )
    env = make_env(cfg, None)
    with config_key("agents.value_gamma", "gamma"):
        fitted = fit_value(
            env,
            component.actor,
            gamma=cfg.agents.value_gamma,
            max_episode_steps=cfg.env.max_episode_steps,
            rounds=cfg.agents.value_rounds,
        )
    env.close()
    log.info("fitted: validation R^2 %.3f, RMSE %.3g", fitted.stats["validation_r2"], fitted.stats["validation_rmse"])
    return fitted.value


def make_multicalf(cfg: DictConfig, base: Component, alt: Component) -> MultiCALFModule:
    """The Multi-CALF policy of the config's ``multicalf`` block (:meth:`MultiCALFOptions.from_mapping`)."""
    options = MultiCALFOptions.from_mapping(cfg.multicalf)
    if cfg.multicalf.goal_lock and cfg.env.goal_box is None:
        raise ValueError(
            "multicalf.goal_lock=true needs env.goal_box (the goal set the lock hands to the alternative)."
        )
    goal_key = "in_goal" if cfg.multicalf.goal_lock else None
    return MultiCALFModule(base.actor, base.value, alt.actor, alt.value, options=options, goal_key=goal_key)


def run_policy(cfg: DictConfig, policy, primer=None, *, name: str = "policy"):
    """One deterministic batched rollout of ``env.max_episode_steps`` steps, with a progress bar over its steps."""
    env = make_env(cfg, primer)
    desc = f"{name} ({cfg.env.num_envs} episodes)"
    rollout = deterministic_rollout(
        env, cfg.env.max_episode_steps, policy, desc=desc, progress_bar=cfg.output.progress_bar
    )
    env.close()
    return rollout


def single_policy_results(cfg: DictConfig, policy, checkpoint: Path | None, *, name: str) -> dict[str, list]:
    """A single policy's episodes: from ``cache.dir`` when cached there, else run (and cached, atomically)."""

    def run() -> dict[str, list]:
        return episode_results(run_policy(cfg, policy, name=name))

    if checkpoint is None or cfg.cache.dir is None:
        return run()
    env = {k: cfg.env[k] for k in ("seed", "num_envs", "max_episode_steps", "batch_mode")}
    path = cache_file(resolve_path(cfg.cache.dir, launch_folder()), checkpoint, env=cfg.env.name, **env)
    return cached_episodes(path, checkpoint, run, log=log)


@hydra.main(config_path="../conf", config_name="evaluate", version_base="1.3")
@report_errors("evaluation")
def main(cfg: DictConfig) -> dict:
    hydra_cfg = HydraConfig.get()
    out = Path(cfg.output.dir) if cfg.output.dir else Path(hydra_cfg.runtime.output_dir)
    out.mkdir(parents=True, exist_ok=True)
    overrides = " ".join(hydra_cfg.overrides.task) or "(none)"
    try:
        return evaluate(cfg, out, overrides=overrides)
    except KeyboardInterrupt:  # one line, and the run folder says it was cut short
        atomic_write(out / "interrupted.txt", "interrupted (Ctrl-C) before the results were written\n")
        log.error("evaluation interrupted (Ctrl-C); %s holds no results (interrupted.txt)", out)
        raise SystemExit(130) from None
    except Exception as err:  # report_errors logs it; a multirun job records it for scripts/aggregate.py
        if hydra_cfg.mode == RunMode.MULTIRUN:
            atomic_write(out / "error.txt", f"{type(err).__name__}: {err}\n")
        raise  # a single run that wrote nothing leaves no run folder (report_errors removes it)


def check_env_name(name: str) -> None:
    """A clear error for an env id Gymnasium does not know, with its closest registered ids."""
    import difflib

    import gymnasium as gym

    if name == "mock" or name in gym.registry:
        return
    close = difflib.get_close_matches(name, list(gym.registry), n=3)
    hint = f"; did you mean {' or '.join(map(repr, close))}?" if close else ""
    raise ConfigError(f"env.name={name!r} is not a registered Gymnasium env{hint}")


def evaluate(cfg: DictConfig, out: Path, *, overrides: str = "(none)") -> dict:
    torch.set_num_threads(cfg.num_threads)
    check_env_name(cfg.env.name)
    components = load_components(cfg)
    base, alt = components["base"], components["alt"]
    multicalf = make_multicalf(cfg, base, alt)
    names = {role: c.name for role, c in components.items()}
    files: dict[str, Path | None] = {role: c.file for role, c in components.items()}

    unknown = set(cfg.policies) - {"base", "alt", "multicalf"}
    if unknown or "multicalf" not in cfg.policies:
        raise ValueError(
            f"policies must be a subset of [base, alt, multicalf] that includes multicalf; got {list(cfg.policies)}."
        )
    paths = {k: repo_relative(f, REPO_ROOT) if f is not None else None for k, f in files.items()}
    roles = {"base": "base", "alt": "alternative"}
    shown = [(names[k], roles[k], paths[k]) for k in ("base", "alt") if k in cfg.policies]
    env = {"env": cfg.env.name, "seed": cfg.env.seed, "max_episode_steps": cfg.env.max_episode_steps}
    log.info(start_line(shown, episodes=cfg.env.num_envs, out=out, **env))
    stats = {"level": cfg.stats.level, "resamples": cfg.stats.bootstrap_resamples, "seed": cfg.stats.seed}
    steps = cfg.env.max_episode_steps
    rows, episodes_of = [], {}
    for key, agent in (("base", base), ("alt", alt)):
        if key in cfg.policies:
            episodes_of[names[key]] = single_policy_results(cfg, agent.actor, files[key], name=names[key])
            rows.append(summarize_policy(names[key], episodes_of[names[key]], max_episode_steps=steps, **stats))
    mc_rollout = run_policy(cfg, multicalf, multicalf.make_tensordict_primer(), name="Multi-CALF")
    mc_episodes = episode_results(mc_rollout)
    rows.append(summarize_policy("Multi-CALF", mc_episodes, max_episode_steps=steps, **stats))

    singles = sorted(rows[:-1], key=lambda r: -r["mean_return"])  # the better component first
    comparisons = [paired_comparison(mc_episodes, episodes_of[r["policy"]], r["policy"], **stats) for r in singles]
    alive = first_episode_mask(mc_rollout["next", "done"]).squeeze(-1).reshape(-1, mc_rollout.shape[-1])
    use_base = mc_rollout["multicalf", "use_base"].squeeze(-1).reshape(-1, mc_rollout.shape[-1])
    extra = {
        "level": cfg.stats.level,
        "max_episode_steps": steps,
        **base_action_stats(use_base, alive),
        "alt_share": 1.0 - float((use_base & alive).sum()) / max(int(alive.sum()), 1),
        "relax_total": multicalf.relax.total(),
        "pair": {
            "base": paths["base"] or names["base"],
            "alt": paths["alt"] or names["alt"],
            "base_policy": names["base"],
            "alt_policy": names["alt"],
        },
        "config": {"env": cfg.env.name, "seed": cfg.env.seed, **{k: cfg.multicalf[k] for k in cfg.multicalf}},
    }
    md = write_tables(out, rows, comparisons, extra)
    if cfg.output.figures:
        observations = mc_rollout["observation"].reshape(-1, mc_rollout.shape[-1], mc_rollout["observation"].shape[-1])
        write_figures(out, rows, use_base, alive, multicalf.relax, observations)
    log.info("overrides: %s; results in %s\n%s", overrides, out, md)
    return {"rows": rows, "comparison": comparisons[0] if comparisons else None, "comparisons": comparisons, **extra}


def render_only(folders: list[str]) -> int:
    """``--render-only FOLDER [FOLDER ...]``: each run folder's tables written again from its ``results.json``, no
    rollout, the verdicts by the current rule (:func:`torchrl_multicalf.evaluation.report.rewrite_tables`)."""
    if not folders:
        print("usage: python scripts/evaluate.py --render-only RUN_FOLDER [RUN_FOLDER ...]", file=sys.stderr)
        return 2
    for folder in folders:
        _, verdicts = rewrite_tables(folder)
        changed = [f"{against}: {old} -> {new}" for against, old, new in verdicts if old != new]
        print(f"{folder}: {'; '.join(changed) if changed else 'no verdict changed'}")
    return 0


if __name__ == "__main__":
    if sys.argv[1:2] == ["--render-only"]:  # before Hydra, which takes no flags of its own
        sys.exit(render_only(sys.argv[2:]))
    main()
