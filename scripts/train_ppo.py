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
import time
import warnings
from pathlib import Path

import hydra
import numpy as np
import torch
import tqdm
from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_original_cwd
from omegaconf import DictConfig
from tensordict.nn import TensorDictSequential
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import ClipTransform, TransformedEnv, VecNorm

from torchrl_multicalf.agents import make_ppo_actor, make_ppo_loss, make_ppo_value
from torchrl_multicalf.agents.checkpoint import (
    CheckpointError,
    library_versions,
    read_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
    write_snapshot,
)
from torchrl_multicalf.agents.observation_normalizer import ObservationNormalizer
from torchrl_multicalf.agents.running_normalizer import RunningObservationNormalizer
from torchrl_multicalf.compile import compile_settings
from torchrl_multicalf.envs.gym_factory import make_gym_env
from torchrl_multicalf.experiments.cli import continue_in, report_errors
from torchrl_multicalf.experiments.episode_tracker import EpisodeTracker
from torchrl_multicalf.experiments.ppo_update import LOSS_KEYS, PPOUpdate
from torchrl_multicalf.experiments.training import (
    StopRequest,
    check_env_id,
    check_resumable,
    config_to_dict,
    eval_metrics,
    evaluate_episodes,
    evaluation_message,
    log_metrics,
    make_adam,
    open_logger,
    plot_learning_curve,
    quiet_third_party_warnings,
    resolve_path,
    run_summary,
    worker_init,
)
from torchrl_multicalf.experiments.training_schedule import TrainingSchedule

NORMALIZED = "observation_normalized"  # what the actor and value read when the policy normalises
log = logging.getLogger(__name__)  # Hydra writes it to the console and to the job's train_*.log


def make_train_env(cfg: DictConfig, *, seed: int | None, num_envs: int | None = None):
    """The training env; ``VecNorm`` + clip on it only with ``env.normalizer=env``."""
    extra = []
    if cfg.env.normalize_observation and cfg.env.normalizer == "env":
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            extra = [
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


def vecnorm_of(env) -> VecNorm | None:
    if not isinstance(env, TransformedEnv):  # env.bookkeeping=false without VecNorm: no transforms at all
        return None
    for t in env.transform:
        if isinstance(t, VecNorm):
            return t
    return None


def frozen_norm(cfg: DictConfig, norm: VecNorm | RunningObservationNormalizer | None) -> dict | None:
    """The statistics the checkpoint ships (``load_ppo`` puts them in front of the actor and the value)."""
    if norm is None:
        return None
    if isinstance(norm, RunningObservationNormalizer):
        loc, scale = norm.loc, norm.scale
    else:
        loc, scale = norm.loc["observation"], norm.scale["observation"]
    return {
        "loc": loc.detach().clone().float(),
        "scale": scale.detach().clone().float(),
        "clip": float(cfg.env.obs_clip),
    }


def eval_policy(actor, norm: dict | None):
    """The actor as Multi-CALF will run it: raw observations, frozen normalisation in front."""
    if norm is None:
        return actor
    normalizer = ObservationNormalizer(norm["loc"], norm["scale"], clip=norm["clip"], out_key="observation")
    return TensorDictSequential(normalizer, actor)


@hydra.main(config_path="../conf", config_name="ppo", version_base="1.3")
@report_errors("training")
def main(cfg: DictConfig) -> None:
    quiet_third_party_warnings()
    torch.set_num_threads(cfg.optim.num_threads)
    run_dir = Path(HydraConfig.get().runtime.output_dir)
    torch.manual_seed(cfg.env.seed)
    np.random.seed(cfg.env.seed)

    frames, updates, eval_history = 0, 0, []
    resume, ts = None, {}
    if cfg.checkpoint.resume:
        path = resolve_path(cfg.checkpoint.resume, get_original_cwd())
        resume = read_checkpoint(path, algo="ppo")
        check_env_id(resume, cfg.env.name, path)
        ts = dict(check_resumable(resume, path))
        # logs, checkpoints and snapshots continue in the run's own folder; no new run folder is left
        run_dir = continue_in(path.resolve().parent)
        frames, updates = resume["frames"], ts["updates"]
        eval_history = list(ts.get("eval_history", []))

    check_collection(cfg)
    in_policy = bool(cfg.env.normalize_observation) and cfg.env.normalizer == "policy"
    obs_key = NORMALIZED if in_policy else "observation"
    train_env = make_train_env(cfg, seed=cfg.env.seed + frames)
    eval_env = make_gym_env(
        cfg.env.name,
        num_envs=cfg.logger.eval_episodes,
        max_episode_steps=cfg.env.max_episode_steps,
        seed=cfg.env.seed + 10_000,
    )
    action_spec = train_env.action_spec_unbatched
    obs_dim = train_env.observation_spec["observation"].shape[-1]
    net = {"hidden_sizes": list(cfg.network.hidden_sizes), "activation": cfg.network.activation}
    actor = make_ppo_actor(obs_dim, action_spec, observation_key=obs_key, **net)
    value = make_ppo_value(obs_dim, observation_key=obs_key, **net)
    normalizer = None
    if in_policy:  # the statistics live in the collection policy; the trainer updates them per batch
        normalizer = RunningObservationNormalizer(
            obs_dim, decay=cfg.env.vecnorm_decay, eps=cfg.env.vecnorm_eps, clip=cfg.env.obs_clip, out_key=NORMALIZED
        )
    collect_policy = actor if normalizer is None else TensorDictSequential(normalizer, actor)
    loss, gae = make_ppo_loss(
        actor,
        value,
        gamma=cfg.loss.gamma,
        gae_lambda=cfg.loss.gae_lambda,
        clip_epsilon=cfg.loss.clip_epsilon,
        critic_coeff=cfg.loss.critic_coeff,
        entropy_coeff=cfg.loss.entropy_coeff,
        loss_critic_type=cfg.loss.loss_critic_type,
    )
    optim = make_adam(
        loss.parameters(),
        lr=cfg.optim.lr,
        eps=cfg.optim.adam_eps,
        fused=cfg.optim.fused,
        state=ts["optim"] if resume is not None else None,
    )
    vecnorm = vecnorm_of(train_env)
    norm = normalizer if normalizer is not None else vecnorm
    if resume is not None:
        actor.load_state_dict(resume["weights"]["actor"])
        value.load_state_dict(resume["weights"]["value"])
        if vecnorm is not None and ts.get("vecnorm") is not None:
            train_env.reset()
            vecnorm.load_state_dict(ts["vecnorm"])
        if normalizer is not None:
            if ts.get("normalizer") is None:
                raise CheckpointError(
                    f"checkpoint {str(path)!r} was trained with env.normalizer=env (VecNorm statistics); resume it "
                    "with env.normalizer=env."
                )
            normalizer.load_state_dict(ts["normalizer"])
        set_rng_state(ts["rng"])

    step = PPOUpdate(loss, optim, gae, max_grad_norm=cfg.optim.max_grad_norm, compile=cfg.optim.compile_update)
    remaining = cfg.collector.total_frames - frames
    if remaining <= 0:
        raise ValueError(
            f"checkpoint.resume already holds {frames} frames >= collector.total_frames="
            f"{cfg.collector.total_frames}; raise collector.total_frames to train further."
        )
    collector = make_collector(cfg, train_env, collect_policy, total_frames=remaining, seed=cfg.env.seed + frames)
    buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.collector.frames_per_batch),
        sampler=SamplerWithoutReplacement(),
        batch_size=cfg.loss.mini_batch_size,
    )
    minibatches = cfg.collector.frames_per_batch // cfg.loss.mini_batch_size
    total_updates = (cfg.collector.total_frames // cfg.collector.frames_per_batch) * cfg.loss.ppo_epochs * minibatches

    logger = open_logger(
        cfg.logger.backend,
        cfg.logger.exp_name,
        run_dir,
        state=ts.get("logger"),
        wandb_kwargs=cfg.logger.get("wandb_kwargs"),
    )
    pbar = tqdm.tqdm(total=cfg.collector.total_frames, initial=frames, disable=not cfg.logger.progress_bar)
    ckpt_path = resolve_path(cfg.checkpoint.path, run_dir)
    schedule = TrainingSchedule.from_config(cfg, frames=frames)

    snapshot_dir = resolve_path(cfg.checkpoint.snapshot_dir, run_dir)

    def write_checkpoint(snapshot: bool = False) -> None:
        payload = {
            "algo": "ppo",
            "env_id": cfg.env.name,
            "frames": int(frames),
            "obs_dim": int(obs_dim),
            "action_low": action_spec.space.low.clone(),
            "action_high": action_spec.space.high.clone(),
            "network": net,
            "weights": {"actor": actor.state_dict(), "value": value.state_dict()},
            "obs_norm": frozen_norm(cfg, norm),
            "config": config_to_dict(cfg),
            "versions": library_versions(),
            "train_state": {
                "optim": optim.state_dict(),
                "vecnorm": vecnorm.state_dict() if vecnorm is not None else None,
                "normalizer": normalizer.state_dict() if normalizer is not None else None,
                "updates": int(updates),
                "rng": rng_state(),
                "eval_history": eval_history,
                "logger": logger.state_dict() if logger is not None else None,
            },
        }
        if snapshot:
            write_snapshot(snapshot_dir, payload)
        else:
            save_checkpoint(ckpt_path, payload)

    episodes = EpisodeTracker()  # train/reward and train/episode_length, from the batches
    t0, start_frames, last_eval = time.perf_counter(), frames, float("nan")
    with StopRequest() as stop:
        t_wait = time.perf_counter()
        for batch in collector:
            t_collected = time.perf_counter()
            batch_frames = batch.numel()
            frames += batch_frames
            metrics: dict[str, float] = {}
            metrics.update(episodes.metrics(batch))
            if normalizer is not None:  # with the statistics the batch was collected with
                batch.set(("next", NORMALIZED), normalizer.normalize(batch.get(("next", "observation"))))
            t_train = time.perf_counter()
            losses = []
            for _ in range(cfg.loss.ppo_epochs):
                batch = step.estimate(batch)
                buffer.extend(batch.reshape(-1))
                for _ in range(minibatches):
                    if cfg.optim.anneal_lr:
                        step.set_lr(cfg.optim.lr * max(0.0, 1.0 - updates / total_updates))
                    updates += 1
                    losses.append(step(buffer.sample()))
            t_trained = time.perf_counter()
            stacked = torch.stack(losses)
            for key in LOSS_KEYS:
                metrics[f"train/{key}"] = stacked[key].mean().item()
            metrics["train/lr"] = step.lr
            if normalizer is not None:  # then fold the batch in, and send weights and statistics to the workers
                normalizer.update(batch.get("observation"))
            collector.update_policy_weights_()
            due = schedule.advance(frames, stop)
            if due.evaluate:
                # the collection policy already carries its normaliser (evaluation does not update it)
                policy = collect_policy if normalizer is not None else eval_policy(actor, frozen_norm(cfg, vecnorm))
                evaluation = eval_metrics(*evaluate_episodes(eval_env, policy, max_steps=cfg.env.max_episode_steps))
                last_eval = evaluation["eval/reward"]
                log.info(evaluation_message(frames, evaluation, cfg.logger.eval_episodes))
                eval_history.append([frames, last_eval, evaluation["eval/reward_std"]])
                metrics.update(evaluation)
            metrics["time/fps"] = (frames - start_frames) / (time.perf_counter() - t0)
            metrics["time/collect"] = t_collected - t_wait  # waiting for the collector's batch
            metrics["time/train"] = t_trained - t_train  # the batch's gradient steps
            log_metrics(logger, metrics, frames)
            pbar.update(batch_frames)
            pbar.set_postfix(fps=f"{metrics['time/fps']:.0f}", eval=f"{last_eval:.0f}")
            if due.snapshot:
                write_checkpoint(snapshot=True)
            if due.checkpoint:
                write_checkpoint()
            if due.stop:
                log.info(stop.message(frames, ckpt_path))
                break
            t_wait = time.perf_counter()
    collector.shutdown()
    pbar.close()
    curve = None
    if logger is not None and cfg.logger.backend == "csv":
        scalars = run_dir / cfg.logger.exp_name / "scalars"
        curve = plot_learning_curve(scalars, run_dir / "learning_curve.png", title=f"PPO on {cfg.env.name}")
    eval_env.close()
    train_env.close(raise_if_closed=False)  # the collector's shutdown closes a ParallelEnv itself
    log.info("%s", run_summary(run_dir, ckpt_path, frames, eval_history, learning_curve=curve))


if __name__ == "__main__":
    main()
