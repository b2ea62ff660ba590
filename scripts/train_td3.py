"""Train TD3 with TorchRL (``TD3Loss``, ``SoftUpdate``, ``Collector``, ``TensorDictReplayBuffer``).

Run ``python scripts/train_td3.py`` (Hopper-v5, 1M frames) or override any key of
``conf/td3.yaml``, e.g. ``python scripts/train_td3.py collector.total_frames=300_000``.
Resume a run with ``checkpoint.resume=PATH``: frame counter, networks, optimisers, target
networks, RNG, logs (in the checkpoint's own run folder) and, with ``checkpoint.save_buffer=true``,
the replay buffer (stored inside the checkpoint, never loaded from a path) continue. SIGINT and
SIGTERM write a final checkpoint after the current batch and exit cleanly.

``python scripts/train_td3.py --config-name td3_guarded`` trains with a *guarded* collector (Pendulum-v1): Multi-CALF
combines the TD3 actor being trained (with its exploration noise; the base) and the energy swing-up controller with
its fitted value (the alternative), so the alternative's goal-reaching guarantee holds while TD3 explores. The base
critic is TD3's own twin critic, live (``TwinQValue.from_td3_loss(loss, live=True)``), and the actor is the module
being trained, so the guard always acts with the current weights. ``multicalf.mode=module`` makes
``MultiCALFModule`` the collector's policy (the warm-up frames then come from the guarded untrained actor instead of
uniform random actions, so they are guarded too); ``multicalf.mode=transform`` keeps the plain actor as the policy
and applies ``MultiCALFTransform`` on the env side. Either way the replay buffer holds the *executed* action under
``"action"`` (what ``TD3Loss`` learns from) and the base's proposal under ``("multicalf", "action_base")``
(``("next", "multicalf", "action_base")`` in transform mode). The logs add, per finished episode, the base actions
(``train/base_actions``, against ``relax.total()``), whether it ended in the goal set (``train/goal_at_end``) and its
worst distance from it (``train/worst_distance``, from :class:`~torchrl_multicalf.envs.episode_max.EpisodeMax`).
``--config-name td3_guarded_linear`` does the same on the linear system (``env.name=LinearSystem``, the double
integrator of the guarantee checks) with the LQR controller and its exact cost-to-go as the alternative.
"""

from __future__ import annotations

import logging
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_original_cwd
from omegaconf import DictConfig
from torchrl.collectors import Collector

from torchrl_multicalf import MultiCALFModule, MultiCALFTransform, TwinQValue
from torchrl_multicalf.agents import load_value
from torchrl_multicalf.agents.components import resolve
from torchrl_multicalf.cli import config_key, continue_in, report_errors
from torchrl_multicalf.controllers.double_integrator_lqr import DoubleIntegratorLQR
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs.episode_max import EpisodeMax
from torchrl_multicalf.envs.goal_distance import BoxGoalDistance
from torchrl_multicalf.envs.gym_factory import make_gym_env
from torchrl_multicalf.envs.linear_system import make_linear_system_env
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.training.helpers import (
    quiet_third_party_warnings,
)
from torchrl_multicalf.training.loop import Resume, TrainingLoop, remaining_frames
from torchrl_multicalf.training.td3_learner import TD3Learner

log = logging.getLogger(__name__)  # Hydra writes it to the console and to the job's train_*.log
LINEAR_SYSTEM = "LinearSystem"  # env.name of the native linear system (not a Gymnasium id)
ALTERNATIVES = {"energy_swing_up": "Pendulum-v1", "lqr": LINEAR_SYSTEM}  # multicalf.alternative -> its env.name


def make_env(cfg: DictConfig, *, num_envs: int, seed: int, bookkeeping: bool = True):
    """The training (``bookkeeping=cfg.env.bookkeeping``) or evaluation env (the standard transforms)."""
    if cfg.env.name == LINEAR_SYSTEM:  # the double integrator of the guarantee checks (conf/td3_guarded_linear.yaml)
        return make_linear_system_env(
            num_envs=num_envs, max_episode_steps=cfg.env.max_episode_steps, seed=seed, **cfg.env.linear
        )
    return make_gym_env(
        cfg.env.name,
        num_envs=num_envs,
        batch_mode=cfg.env.batch_mode,
        max_episode_steps=cfg.env.max_episode_steps,
        seed=seed,
        bookkeeping=bookkeeping,
    )


def check_bookkeeping(cfg: DictConfig) -> None:
    if not isinstance(cfg.env.bookkeeping, bool):
        raise ValueError(f"env.bookkeeping must be true or false; got {cfg.env.bookkeeping!r}.")
    if not cfg.env.bookkeeping and cfg.get("multicalf") is not None:
        raise ValueError(
            "a config with a multicalf block needs env.bookkeeping=true: Multi-CALF and the goal transforms read "
            "InitTracker's is_init on the training env."
        )


def energy_alternative(m: DictConfig) -> tuple:
    """Pendulum-v1: the energy swing-up controller and its fitted value (``multicalf.value``)."""
    return EnergySwingUpController(), load_value(resolve(m.value, get_original_cwd()))


def lqr_alternative(cfg: DictConfig) -> tuple:
    """The linear system: the LQR controller of ``env.linear`` and its exact cost-to-go ``-x'Px``."""
    lqr = DoubleIntegratorLQR(dt=cfg.env.linear.dt, r=cfg.env.linear.r)
    return lqr.controller(), lqr.value()


def make_guard(cfg: DictConfig, explore, loss, train_env) -> tuple:
    """The collector's policy, with the Multi-CALF guard when ``multicalf.enabled``; appends its transforms.

    Returns ``(policy, relax)``: ``MultiCALFModule`` in ``module`` mode, the exploring actor in ``transform`` mode
    (``MultiCALFTransform`` on ``train_env``), or the exploring actor and ``None`` when the guard is off. A config
    with a ``multicalf`` block gets the goal box on ``train_env`` either way, so a plain run logs the same goal rate.
    """
    m = cfg.get("multicalf")
    if m is None:
        return explore, None
    if cfg.env.name != LINEAR_SYSTEM:  # the linear system writes its own goal distance (to the ball)
        train_env.append_transform(BoxGoalDistance(list(m.goal_center), list(m.goal_half_widths)))
    train_env.append_transform(EpisodeMax("goal_distance"))  # the episode's worst distance from the goal set
    if not m.enabled:
        return explore, None
    if ALTERNATIVES.get(m.alternative) != cfg.env.name:
        raise ValueError(
            f"multicalf.alternative: the guarded training supports {ALTERNATIVES} (alternative: env.name); got "
            f"alternative={m.alternative!r} on env.name={cfg.env.name!r}."
        )
    if m.mode not in ("module", "transform"):
        raise ValueError(f"multicalf.mode must be 'module' or 'transform'; got {m.mode!r}.")
    alt = lqr_alternative(cfg) if m.alternative == "lqr" else energy_alternative(m)
    with config_key("multicalf.base_reduce", "reduce"):
        value = TwinQValue.from_td3_loss(loss, reduce=m.base_reduce, live=True)
    options = MultiCALFOptions.from_mapping(m)
    if m.mode == "module":
        policy = MultiCALFModule(explore, value, *alt, options=options)
        train_env.append_transform(policy.make_tensordict_primer())
        return policy, options.relax
    train_env.append_transform(MultiCALFTransform(alt[0], value, alt[1], options=options))
    return explore, options.relax


@hydra.main(config_path="../conf", config_name="td3", version_base="1.3")
@report_errors("training")
def main(cfg: DictConfig) -> None:
    quiet_third_party_warnings()
    torch.set_num_threads(cfg.optim.num_threads)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    torch.manual_seed(cfg.env.seed)
    np.random.seed(cfg.env.seed)
    # a resumed run takes its checkpoint's settings, with only the keys this command line gives changed (logged)
    overrides = HydraConfig.get().overrides.task
    resume, cfg = Resume.for_config(cfg, algo="td3", overrides=overrides, launch_dir=get_original_cwd())
    if resume is not None:
        torch.set_num_threads(cfg.optim.num_threads)
        run_dir = continue_in(resume.run_dir)  # the job log and Hydra's record move there; no new run folder is left
    frames = resume.frames if resume is not None else 0
    remaining = remaining_frames(cfg.collector.total_frames, frames)

    # A resumed run re-seeds its envs with seed + frames, so it does not replay old episodes.
    check_bookkeeping(cfg)
    lean = cfg.env.name != LINEAR_SYSTEM and not cfg.env.bookkeeping
    train_env = make_env(cfg, num_envs=cfg.env.num_envs, seed=cfg.env.seed + frames, bookkeeping=not lean)
    eval_env = make_env(cfg, num_envs=cfg.logger.eval_episodes, seed=cfg.env.seed + 10_000)
    ts = resume.train_state if resume is not None else None
    learner = TD3Learner.from_config(cfg, train_env, train_state=ts, bookkeeping=not lean)
    policy, learner.relax = make_guard(cfg, learner.explore, learner.loss, train_env)
    if resume is not None:
        resume.restore_rng()
    guarded_module = isinstance(policy, MultiCALFModule)
    collector = Collector(
        train_env,
        policy,
        frames_per_batch=cfg.collector.frames_per_batch,
        total_frames=remaining,
        # a guarding module collects the warm-up frames itself (random actions would bypass the guard)
        init_random_frames=0 if guarded_module else max(0, cfg.collector.init_random_frames - frames),
        device=cfg.collector.device,
        auto_register_policy_transforms=False,
    )
    collector.set_seed(cfg.env.seed + frames)
    loop = TrainingLoop.from_config(cfg, collector, learner, eval_env=eval_env, run_dir=run_dir, resume=resume)
    loop.run()
    eval_env.close()
    train_env.close(raise_if_closed=False)  # the collector's shutdown closes a ParallelEnv itself
    log.info("%s", loop.report(title=f"TD3 on {cfg.env.name}"))


if __name__ == "__main__":
    main()
