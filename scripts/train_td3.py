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
worst distance from it (``train/worst_distance``, from :class:`~torchrl_multicalf.experiments.episode_max.EpisodeMax`).
``--config-name td3_guarded_linear`` does the same on the linear system (``env.name=LinearSystem``, the double
integrator of the guarantee checks) with the LQR controller and its exact cost-to-go as the alternative.
"""

from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import numpy as np
import torch
import tqdm
from hydra.core.hydra_config import HydraConfig
from hydra.utils import get_original_cwd
from omegaconf import DictConfig
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_multicalf import MultiCALFModule, MultiCALFTransform, TwinQValue
from torchrl_multicalf.agents import (
    load_value,
    make_td3_actor,
    make_td3_exploration,
    make_td3_loss,
    make_td3_qvalue,
)
from torchrl_multicalf.agents.checkpoint import (
    CheckpointError,
    library_versions,
    read_checkpoint,
    rng_state,
    save_checkpoint,
    set_rng_state,
    write_snapshot,
)
from torchrl_multicalf.controllers.energy_swing_up import EnergySwingUpController
from torchrl_multicalf.envs.gym_factory import BOOKKEEPING_KEYS, make_gym_env
from torchrl_multicalf.experiments.cli import config_key, continue_in, report_errors
from torchrl_multicalf.experiments.double_integrator_lqr import DoubleIntegratorLQR
from torchrl_multicalf.experiments.episode_max import EpisodeMax
from torchrl_multicalf.experiments.episode_tracker import EpisodeTracker
from torchrl_multicalf.experiments.goal_distance import BoxGoalDistance
from torchrl_multicalf.experiments.linear_system import make_linear_system_env
from torchrl_multicalf.experiments.td3_update import TD3Update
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
)
from torchrl_multicalf.experiments.training_schedule import TrainingSchedule
from torchrl_multicalf.modules.options import MultiCALFOptions

REPO_ROOT = Path(__file__).resolve().parents[1]  # multicalf.value is relative to it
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


def make_agent(cfg: DictConfig, env):
    action_spec = env.action_spec_unbatched
    obs_dim = env.observation_spec["observation"].shape[-1]
    net = {"hidden_sizes": list(cfg.network.hidden_sizes), "activation": cfg.network.activation}
    actor = make_td3_actor(obs_dim, action_spec, **net)
    qvalue = make_td3_qvalue(obs_dim, action_spec.shape[-1], **net)
    explore = make_td3_exploration(actor, action_spec, sigma=cfg.loss.exploration_noise)
    loss, updater = make_td3_loss(
        actor,
        qvalue,
        action_spec,
        gamma=cfg.loss.gamma,
        loss_function=cfg.loss.loss_function,
        policy_noise=cfg.loss.policy_noise,
        noise_clip=cfg.loss.noise_clip,
        polyak=cfg.loss.target_update_polyak,
        deactivate_vmap=cfg.loss.deactivate_vmap,
    )
    return actor, explore, loss, updater, obs_dim, action_spec


def energy_alternative(m: DictConfig) -> tuple:
    """Pendulum-v1: the energy swing-up controller and its fitted value (``multicalf.value``)."""
    return EnergySwingUpController(), load_value(resolve_path(m.value, REPO_ROOT))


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


def guard_metrics(batch, relax) -> dict[str, float]:
    """Per finished episode: whether it ended in the goal set, its worst distance from it and, when guarded, its
    base actions (means over the batch's finished episodes; ``_max``: the largest)."""
    done = batch["next", "done"].squeeze(-1)
    if not done.any() or ("next", "goal_distance") not in batch.keys(True):
        return {}
    worst = batch["next", "episode_max_goal_distance"].squeeze(-1)[done].double()
    metrics = {
        "train/goal_at_end": (batch["next", "goal_distance"].squeeze(-1)[done] == 0).double().mean().item(),
        "train/worst_distance": worst.mean().item(),
        "train/worst_distance_max": worst.max().item(),
    }
    if relax is not None:
        counts = batch["next", "multicalf", "base_count"].squeeze(-1)[done].double()
        metrics.update(
            {
                "train/base_actions": counts.mean().item(),
                "train/base_actions_max": counts.max().item(),
                "train/relax_total": relax.total(),
            }
        )
    return metrics


def make_optimizers(cfg: DictConfig, loss, ts: dict | None = None):
    kwargs = {"lr": cfg.optim.lr, "eps": cfg.optim.adam_eps, "fused": cfg.optim.fused}
    actor_state, critic_state = (None, None) if ts is None else (ts["opt_actor"], ts["opt_critic"])
    opt_actor = make_adam(loss.actor_network_params.flatten_keys().values(), state=actor_state, **kwargs)
    opt_critic = make_adam(loss.qvalue_network_params.flatten_keys().values(), state=critic_state, **kwargs)
    return opt_actor, opt_critic


def checkpoint_payload(cfg, actor, loss, opts, obs_dim, action_spec, frames, updates, extra):
    q_params = loss.qvalue_network_params.detach().flatten_keys(".")
    return {
        "algo": "td3",
        "env_id": cfg.env.name,
        "frames": int(frames),
        "obs_dim": int(obs_dim),
        "action_low": action_spec.space.low.clone(),
        "action_high": action_spec.space.high.clone(),
        "network": {
            "hidden_sizes": list(cfg.network.hidden_sizes),
            "activation": cfg.network.activation,
        },
        "weights": {
            "actor": actor.state_dict(),
            "qvalue": {k: v.clone() for k, v in q_params.items()},
        },
        "obs_norm": None,
        "config": config_to_dict(cfg),
        "versions": library_versions(),
        "train_state": {
            "loss": loss.state_dict(),
            "opt_actor": opts[0].state_dict(),
            "opt_critic": opts[1].state_dict(),
            "updates": int(updates),
            "rng": rng_state(),
            **extra,
        },
    }


def replay_state(replay_buffer: TensorDictReplayBuffer) -> dict:
    """The filled part of the replay buffer and its writer's cursor, as plain tensors (``weights_only``-safe).

    The rows are copied out of the storage: a slice is a view that ``torch.save`` writes with the whole
    preallocated storage behind it (``optim.buffer_size`` rows, 142 MB for a Hopper checkpoint of 4,000 frames).
    TorchRL's own ``state_dict()`` holds the whole storage too, and ``dumps`` writes pickles to a folder.
    """
    n = len(replay_buffer)
    data = replay_buffer.storage[:n].clone().to_dict() if n else {}
    return {"len": n, "data": data, "writer": replay_buffer.writer.state_dict()}


def restore_replay(replay_buffer: TensorDictReplayBuffer, state: dict, *, bookkeeping: bool, path: str) -> None:
    """Refill the buffer; a buffer collected with the standard transforms loses their entries on a lean env."""
    if state["len"]:
        data = TensorDict(state["data"], batch_size=[state["len"]])
        stored = BOOKKEEPING_KEYS[0] in data.keys()
        if bookkeeping and not stored:
            raise CheckpointError(
                f"checkpoint {path!r} holds a replay buffer collected with env.bookkeeping=false (no "
                f"{BOOKKEEPING_KEYS} entries); resume it with env.bookkeeping=false."
            )
        if not bookkeeping and stored:  # the entries only the transforms wrote; TD3Loss reads none of them
            data = data.exclude(*BOOKKEEPING_KEYS, *(("next", key) for key in BOOKKEEPING_KEYS))
        replay_buffer.extend(data)
    replay_buffer.writer.load_state_dict(state["writer"])


def resume_state(path: str) -> tuple[dict, Path]:
    """The checkpoint to continue from and its run folder (logs, checkpoints and snapshots continue there)."""
    resume = read_checkpoint(path, algo="td3")
    ts = check_resumable(resume, path)
    if "buffer_dir" in ts:
        raise CheckpointError(
            f"checkpoint {path!r} points at a replay-buffer folder ({ts['buffer_dir']!r}); this version does not "
            "load buffers from paths (TorchRL's ReplayBuffer.loads unpickles files there, so a tampered checkpoint "
            "could run code). Resume from a checkpoint written by this version (the buffer is stored inside it)."
        )
    return resume, Path(path).resolve().parent


@hydra.main(config_path="../conf", config_name="td3", version_base="1.3")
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
        resume, run_dir = resume_state(resolve_path(cfg.checkpoint.resume, get_original_cwd()).as_posix())
        run_dir = continue_in(run_dir)  # the job log and Hydra's record move there; no new run folder is left
        check_env_id(resume, cfg.env.name, cfg.checkpoint.resume)
        ts = resume["train_state"]
        frames, updates = resume["frames"], ts["updates"]
        eval_history = list(ts.get("eval_history", []))

    # A resumed run re-seeds its envs with seed + frames, so it does not replay old episodes.
    check_bookkeeping(cfg)
    lean = cfg.env.name != LINEAR_SYSTEM and not cfg.env.bookkeeping
    train_env = make_env(cfg, num_envs=cfg.env.num_envs, seed=cfg.env.seed + frames, bookkeeping=not lean)
    eval_env = make_env(cfg, num_envs=cfg.logger.eval_episodes, seed=cfg.env.seed + 10_000)
    actor, explore, loss, updater, obs_dim, action_spec = make_agent(cfg, train_env)
    opts = make_optimizers(cfg, loss, ts if resume is not None else None)
    policy, relax = make_guard(cfg, explore, loss, train_env)
    guarded_module = isinstance(policy, MultiCALFModule)

    ckpt_path = resolve_path(cfg.checkpoint.path, run_dir)
    replay_buffer = TensorDictReplayBuffer(
        storage=LazyTensorStorage(cfg.optim.buffer_size), batch_size=cfg.optim.batch_size
    )
    if resume is not None:
        loss.load_state_dict(ts["loss"])
        set_rng_state(ts["rng"])
        if ts.get("replay") is not None:
            restore_replay(replay_buffer, ts["replay"], bookkeeping=not lean, path=str(cfg.checkpoint.resume))

    compile_update = cfg.optim.compile_update
    if not (isinstance(compile_update, bool) or compile_update in ("critic", "dynamo")):
        raise ValueError(f"optim.compile_update must be true, false, critic or dynamo; got {compile_update!r}.")
    update = TD3Update(loss, updater, *opts, compile=compile_update)

    remaining = cfg.collector.total_frames - frames
    if remaining <= 0:
        raise ValueError(
            f"checkpoint.resume already holds {frames} frames >= collector.total_frames="
            f"{cfg.collector.total_frames}; raise collector.total_frames to train further."
        )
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

    logger = open_logger(
        cfg.logger.backend,
        cfg.logger.exp_name,
        run_dir,
        state=ts.get("logger"),
        wandb_kwargs=cfg.logger.get("wandb_kwargs"),
    )
    pbar = tqdm.tqdm(total=cfg.collector.total_frames, initial=frames, disable=not cfg.logger.progress_bar)
    updates_per_batch = int(cfg.collector.frames_per_batch * cfg.optim.utd_ratio)
    schedule = TrainingSchedule.from_config(cfg, frames=frames)
    snapshot_dir = resolve_path(cfg.checkpoint.snapshot_dir, run_dir)

    def write_checkpoint() -> None:
        # the buffer goes inside the checkpoint: one atomic file, nothing to unpickle on resume
        extra = {
            "eval_history": eval_history,
            "replay": replay_state(replay_buffer) if cfg.checkpoint.save_buffer else None,
            "logger": logger.state_dict() if logger is not None else None,
        }
        payload = checkpoint_payload(cfg, actor, loss, opts, obs_dim, action_spec, frames, updates, extra)
        save_checkpoint(ckpt_path, payload)

    def write_weights_snapshot() -> None:
        payload = checkpoint_payload(cfg, actor, loss, opts, obs_dim, action_spec, frames, updates, {})
        write_snapshot(snapshot_dir, payload)

    episodes = EpisodeTracker()  # train/reward and train/episode_length, from the batches
    t0, start_frames, last_eval = time.perf_counter(), frames, float("nan")
    with StopRequest() as stop:
        t_wait = time.perf_counter()
        for batch in collector:
            t_collected = time.perf_counter()
            batch_frames = batch.numel()
            frames += batch_frames
            replay_buffer.extend(batch.reshape(-1))
            metrics: dict[str, float] = {}
            t_train = time.perf_counter()
            if frames >= cfg.collector.init_random_frames:
                q_losses, a_losses = [], []
                for _ in range(updates_per_batch):
                    updates += 1
                    sample = replay_buffer.sample()
                    q_losses.append(update.critic_step(sample))
                    if updates % cfg.loss.policy_update_delay == 0:
                        a_losses.append(update.actor_step(sample))
                metrics["train/q_loss"] = torch.stack(q_losses).mean().item()
                if a_losses:
                    metrics["train/a_loss"] = torch.stack(a_losses).mean().item()
            t_trained = time.perf_counter()
            metrics.update(guard_metrics(batch, relax))
            metrics.update(episodes.metrics(batch))
            due = schedule.advance(frames, stop)
            if due.evaluate:
                evaluation = eval_metrics(*evaluate_episodes(eval_env, actor, max_steps=cfg.env.max_episode_steps))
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
                write_weights_snapshot()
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
        curve = plot_learning_curve(scalars, run_dir / "learning_curve.png", title=f"TD3 on {cfg.env.name}")
    eval_env.close()
    train_env.close(raise_if_closed=False)  # the collector's shutdown closes a ParallelEnv itself
    log.info("%s", run_summary(run_dir, ckpt_path, frames, eval_history, learning_curve=curve))


if __name__ == "__main__":
    main()
