"""Train PPO with TorchRL (``ClipPPOLoss``, ``GAE``, ``Collector``, ``TensorDictReplayBuffer``).

Run ``python scripts/train_ppo.py`` (Hopper-v5, 1M frames) or override any key of
``conf/ppo.yaml``. Observations are normalised during training, by ``VecNorm`` on the env
(``env.normalizer=env``) or by a :class:`~torchrl_multicalf.agents.running_normalizer.RunningObservationNormalizer`
inside the collection policy (``env.normalizer=policy``: the trainer folds each batch into its statistics and
``collector.update_policy_weights_()`` sends them to the collector with the weights, so ``collector.workers=2``
can collect with a ``MultiSyncCollector`` of single-env processes). Either way the checkpoint freezes the
statistics so :func:`torchrl_multicalf.agents.load_ppo` returns modules that read raw observations. Resume with
``checkpoint.resume=PATH`` (logs continue in the checkpoint's run folder). SIGINT and SIGTERM write a final
checkpoint after the current batch and exit cleanly.
"""

from __future__ import annotations

import functools
import logging
import warnings
from pathlib import Path

import hydra
import numpy as np
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_original_cwd
from omegaconf import DictConfig
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import ClipTransform, VecNorm

from torchrl_multicalf.cli import continue_in, report_errors
from torchrl_multicalf.compile import compile_settings
from torchrl_multicalf.envs.gym_factory import make_gym_env
from torchrl_multicalf.training.helpers import (
    quiet_third_party_warnings,
    worker_init,
)
from torchrl_multicalf.training.loop import Resume, TrainingLoop, remaining_frames
from torchrl_multicalf.training.ppo_lagrangian_learner import PPOLagrangianLearner
from torchrl_multicalf.training.ppo_learner import PPOLearner

log = logging.getLogger(__name__)  # Hydra writes it to the console and to the job's train_*.log


def constrained(cfg: DictConfig) -> bool:
    """``constraint.enabled`` (a run saved before the block existed has none: unconstrained)."""
    block = cfg.get("constraint")
    if block is None:
        return False
    if not isinstance(block.enabled, bool):
        raise ValueError(f"constraint.enabled must be true or false; got {block.enabled!r}.")
    if block.enabled and len(block.goal_center) == 0:
        raise ValueError(
            "constraint.enabled=true needs the goal box: constraint.goal_center=[...] and goal_half_widths."
        )
    return block.enabled


def learner_class(cfg: DictConfig) -> type[PPOLearner]:
    """PPO, or PPO-Lagrangian with ``constraint.enabled=true``."""
    return PPOLagrangianLearner if constrained(cfg) else PPOLearner


def constraint_transforms(cfg: DictConfig) -> list:
    """The terminal cost and the time fraction PPO-Lagrangian needs of the env (none without the constraint)."""
    return PPOLagrangianLearner.env_transforms(cfg) if constrained(cfg) else []


def make_train_env(cfg: DictConfig, *, seed: int | None, num_envs: int | None = None):
    """The training env (with the constraint's transforms first); ``VecNorm`` + clip on it only with
    ``env.normalizer=env``."""
    extra = constraint_transforms(cfg)
    if cfg.env.normalize_observation and cfg.env.normalizer == "env":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            extra += [
                VecNorm(in_keys=["observation"], decay=cfg.env.vecnorm_decay, eps=cfg.env.vecnorm_eps),
                ClipTransform(in_keys=["observation"], low=-cfg.env.obs_clip, high=cfg.env.obs_clip),
            ]
    return make_gym_env(
        cfg.env.name,
        num_envs=cfg.env.num_envs if num_envs is None else num_envs,
        batch_mode=cfg.env.batch_mode,
        max_episode_steps=cfg.env.max_episode_steps,
        seed=seed,
        extra_transforms=extra,
        bookkeeping=cfg.env.bookkeeping,
    )


def check_collection(cfg: DictConfig) -> None:
    if cfg.env.normalizer not in ("policy", "env"):
        raise ValueError(f"env.normalizer must be 'policy' or 'env'; got {cfg.env.normalizer!r}.")
    if not isinstance(cfg.env.bookkeeping, bool):
        raise ValueError(f"env.bookkeeping must be true or false; got {cfg.env.bookkeeping!r}.")
    if not isinstance(cfg.collector.compile_policy, bool):
        raise ValueError(f"collector.compile_policy must be true or false; got {cfg.collector.compile_policy!r}.")
    workers = cfg.collector.workers
    if not isinstance(workers, int) or workers < 1:
        raise ValueError(f"collector.workers must be a positive int; got {workers!r}.")
    if workers > 1 and cfg.env.normalize_observation and cfg.env.normalizer == "env":
        raise ValueError(
            f"collector.workers={workers} needs env.normalizer=policy: with env.normalizer=env each worker's VecNorm "
            "would keep its own statistics."
        )
    if workers > 1 and cfg.env.num_envs != 1:
        raise ValueError(f"collector.workers={workers} runs one env per worker; got env.num_envs={cfg.env.num_envs}.")
    if cfg.collector.frames_per_batch % workers:
        raise ValueError(
            f"collector.frames_per_batch={cfg.collector.frames_per_batch} must be a multiple of "
            f"collector.workers={workers} (each worker collects an equal share)."
        )


def make_collector(cfg: DictConfig, train_env, policy, *, total_frames: int, seed: int):
    """One ``Collector`` over ``train_env``, or a ``MultiSyncCollector`` of ``collector.workers`` single-env workers."""
    common = {
        "frames_per_batch": cfg.collector.frames_per_batch,
        "total_frames": total_frames,
        "device": cfg.collector.device,
        # each worker compiles its own copy; the trainer keeps the eager policy for the updates
        "compile_policy": compile_settings() if cfg.collector.compile_policy else False,
    }
    if cfg.collector.workers == 1:
        collector = Collector(train_env, policy, auto_register_policy_transforms=False, **common)
    else:
        make_one = functools.partial(make_train_env, cfg, seed=None, num_envs=1)
        # the workers ignore Ctrl-C (sent to the whole process group): the trainer stops them after its checkpoint
        collector = MultiSyncCollector(
            [make_one] * cfg.collector.workers, policy, cat_results="stack", init_fn=worker_init, **common
        )
    collector.set_seed(seed)
    return collector


@hydra.main(config_path="../conf", config_name="ppo", version_base="1.3")
@report_errors("training")
def main(cfg: DictConfig) -> None:
    quiet_third_party_warnings()
    torch.set_num_threads(cfg.optim.num_threads)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    torch.manual_seed(cfg.env.seed)
    np.random.seed(cfg.env.seed)
    # a resumed run takes its checkpoint's settings, with only the keys this command line gives changed (logged)
    overrides = HydraConfig.get().overrides.task
    resume, cfg = Resume.for_config(cfg, algo="ppo", overrides=overrides, launch_dir=get_original_cwd())
    if resume is not None:
        torch.set_num_threads(cfg.optim.num_threads)
        run_dir = continue_in(resume.run_dir)  # logs, checkpoints and snapshots continue in the run's own folder
    frames = resume.frames if resume is not None else 0
    remaining = remaining_frames(cfg.collector.total_frames, frames)

    check_collection(cfg)
    learner_class(cfg)  # checks the constraint block before any env is built
    train_env = make_train_env(cfg, seed=cfg.env.seed + frames)
    eval_env = make_gym_env(
        cfg.env.name,
        num_envs=cfg.logger.eval_episodes,
        max_episode_steps=cfg.env.max_episode_steps,
        seed=cfg.env.seed + 10_000,
        extra_transforms=constraint_transforms(cfg),
    )
    learner = learner_class(cfg).from_config(
        cfg,
        train_env,
        train_state=resume.train_state if resume is not None else None,
        weights=resume.payload["weights"] if resume is not None else None,
    )
    if resume is not None:
        resume.restore_rng()
    collector = make_collector(
        cfg, train_env, learner.collect_policy, total_frames=remaining, seed=cfg.env.seed + frames
    )
    # sync_weights: the workers' policies (and the running normaliser's statistics) follow the learner's
    loop = TrainingLoop.from_config(
        cfg, collector, learner, eval_env=eval_env, run_dir=run_dir, resume=resume, sync_weights=True
    )
    loop.run()
    eval_env.close()
    train_env.close(raise_if_closed=False)  # the collector's shutdown closes a ParallelEnv itself
    algo = "PPO-Lagrangian" if constrained(cfg) else "PPO"
    log.info("%s", loop.report(title=f"{algo} on {cfg.env.name}"))


if __name__ == "__main__":
    main()
