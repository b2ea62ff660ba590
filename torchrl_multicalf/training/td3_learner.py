"""TD3's side of the training loop: the replay buffer, the update steps, the guard's metrics, its checkpoint part."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

from torchrl_multicalf.agents import make_td3_actor, make_td3_exploration, make_td3_loss, make_td3_qvalue
from torchrl_multicalf.agents.checkpoint import CheckpointError
from torchrl_multicalf.envs.gym_factory import BOOKKEEPING_KEYS
from torchrl_multicalf.training.helpers import make_adam
from torchrl_multicalf.training.td3_update import TD3Update

__all__ = ["TD3Learner", "guard_metrics", "replay_state", "restore_replay"]


def replay_state(replay_buffer: TensorDictReplayBuffer) -> dict[str, Any]:
    """The filled part of a replay buffer and its writer's cursor, as plain tensors (``weights_only``-safe).

    Read through the buffer's public API (``len``, indexing, ``writer.state_dict()``). The rows are copied: a slice
    of the storage is a view that ``torch.save`` writes with the whole preallocated storage behind it
    (``optim.buffer_size`` rows, 142 MB for a Hopper checkpoint of 4,000 frames); TorchRL's own
    ``ReplayBuffer.state_dict()`` holds the whole storage too, and ``dumps`` writes pickles to a folder.

    Examples:
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(1000), batch_size=2)
        >>> _ = rb.extend(TensorDict({"x": torch.arange(3.0)}, batch_size=[3]))
        >>> state = replay_state(rb)
        >>> state["len"], state["data"]["x"].tolist(), state["data"]["x"].untyped_storage().nbytes()
        (3, [0.0, 1.0, 2.0], 12)
    """
    n = len(replay_buffer)
    data = replay_buffer[:n].clone().to_dict() if n else {}
    return {"len": n, "data": data, "writer": replay_buffer.writer.state_dict()}


def restore_replay(
    replay_buffer: TensorDictReplayBuffer, state: dict[str, Any], *, bookkeeping: bool, path: str
) -> None:
    """Refills ``replay_buffer`` from :func:`replay_state`; a buffer collected with the standard transforms loses
    their entries on a lean env (``bookkeeping=False``), and the reverse is refused (naming ``path``).

    Examples:
        >>> rb = TensorDictReplayBuffer(storage=LazyTensorStorage(10), batch_size=2)
        >>> _ = rb.extend(TensorDict({"x": torch.arange(3.0)}, batch_size=[3]))
        >>> again = TensorDictReplayBuffer(storage=LazyTensorStorage(10), batch_size=2)
        >>> restore_replay(again, replay_state(rb), bookkeeping=False, path="td3.pt")
        >>> len(again), again[:]["x"].tolist()
        (3, [0.0, 1.0, 2.0])
    """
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


def guard_metrics(batch: TensorDictBase, relax=None) -> dict[str, float]:
    """Per finished episode of ``batch``: whether it ended in the goal set, its worst distance from it and, when
    guarded (``relax``: the guard's schedule), its base actions (means over the finished episodes; ``_max``: the
    largest). Nothing when no episode finished or the env writes no ``goal_distance``.

    Examples:
        >>> batch = TensorDict({"next": {"done": torch.tensor([[False], [True]]),
        ...     "goal_distance": torch.tensor([[0.5], [0.0]]),
        ...     "episode_max_goal_distance": torch.tensor([[0.5], [0.75]])}}, batch_size=[2])
        >>> guard_metrics(batch)
        {'train/goal_at_end': 1.0, 'train/worst_distance': 0.75, 'train/worst_distance_max': 0.75}
    """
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


class TD3Learner:
    """TD3 (``TD3Loss``, ``SoftUpdate``) learning from a replay buffer, for a
    :class:`~torchrl_multicalf.training.loop.TrainingLoop`.

    Each collected batch goes into the replay buffer; once ``init_random_frames`` frames are in, each batch buys
    ``updates_per_batch`` critic steps on fresh samples, with an actor step (and the target update) on every
    ``policy_update_delay``-th. The metrics are the mean losses and, on a guarded run (``relax`` set by whoever
    builds the guard: the guard's relax schedule), :func:`guard_metrics`.

    Args:
        update (TD3Update): the gradient steps (its ``loss`` and optimisers are the learner's).
        replay_buffer (TensorDictReplayBuffer): the buffer.

    Keyword Args:
        actor (TensorDictModule): the deterministic actor (evaluated; its weights are the checkpoint's).
        obs_dim (int): the observation size.
        action_spec (TensorSpec): the unbatched action spec.
        network (dict): ``hidden_sizes`` and ``activation``.
        updates_per_batch (int): critic steps per batch.
        policy_update_delay (int): critic steps per actor step. Defaults to ``2``.
        init_random_frames (int): frames before the first update. Defaults to ``0``.
        save_buffer (bool): keep the replay buffer in checkpoints. Defaults to ``False``.
        updates (int): critic steps already taken (a resumed run). Defaults to ``0``.

    Examples:
        Built from ``conf/td3.yaml`` (:meth:`from_config`) on Pendulum:

        >>> from hydra import compose, initialize_config_dir
        >>> from torchrl_multicalf.agents.checkpoint import SHIPPED_DIR
        >>> from torchrl_multicalf.envs import make_gym_env
        >>> with initialize_config_dir(str(SHIPPED_DIR.parent / "conf"), version_base="1.3"):
        ...     cfg = compose("td3", ["env.name=Pendulum-v1", "network.hidden_sizes=[8]", "optim.compile_update=false",
        ...         "optim.buffer_size=100", "optim.batch_size=4", "collector.frames_per_batch=4",
        ...         "optim.utd_ratio=0.5"])
        >>> env = make_gym_env("Pendulum-v1", num_envs=1, seed=0)
        >>> learner = TD3Learner.from_config(cfg, env)
        >>> with torch.no_grad():
        ...     batch = env.rollout(4, learner.explore).reshape(-1)
        >>> sorted(learner.learn(batch, frames=cfg.collector.init_random_frames)), learner.updates
        (['train/a_loss', 'train/q_loss'], 2)
    """

    algo = "td3"

    def __init__(
        self,
        update: TD3Update,
        replay_buffer: TensorDictReplayBuffer,
        *,
        actor,
        obs_dim: int,
        action_spec,
        network: dict[str, Any],
        updates_per_batch: int,
        policy_update_delay: int = 2,
        init_random_frames: int = 0,
        save_buffer: bool = False,
        updates: int = 0,
    ) -> None:
        self.update, self.loss, self.replay_buffer = update, update.loss, replay_buffer
        self.actor, self.obs_dim, self.action_spec, self.network = actor, int(obs_dim), action_spec, dict(network)
        self.updates_per_batch, self.policy_update_delay = updates_per_batch, policy_update_delay
        self.init_random_frames, self.save_buffer, self.updates = init_random_frames, save_buffer, updates
        self.relax = None  # the guard's relax schedule, on a guarded run
        self.explore = None  # the exploring actor, when built by from_config

    @classmethod
    def from_config(cls, cfg, env, *, train_state: dict[str, Any] | None = None, bookkeeping: bool = True):
        """The actor, twin critic, loss, optimisers, update and buffer of ``conf/td3.yaml``'s keys for ``env``,
        restored from a checkpoint's ``train_state`` when given (``bookkeeping``: the env writes the standard
        transforms' entries, see :func:`restore_replay`); ``learner.explore`` is the exploring actor."""
        compile_update = cfg.optim.compile_update  # checked before anything is built
        if not (isinstance(compile_update, bool) or compile_update in ("critic", "dynamo")):
            raise ValueError(f"optim.compile_update must be true, false, critic or dynamo; got {compile_update!r}.")
        action_spec = env.action_spec_unbatched
        obs_dim = env.observation_spec["observation"].shape[-1]
        network = {"hidden_sizes": list(cfg.network.hidden_sizes), "activation": cfg.network.activation}
        actor = make_td3_actor(obs_dim, action_spec, **network)
        qvalue = make_td3_qvalue(obs_dim, action_spec.shape[-1], **network)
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
        ts = train_state or {}
        adam = {"lr": cfg.optim.lr, "eps": cfg.optim.adam_eps, "fused": cfg.optim.fused}
        opt_actor = make_adam(loss.actor_network_params.flatten_keys().values(), state=ts.get("opt_actor"), **adam)
        opt_critic = make_adam(loss.qvalue_network_params.flatten_keys().values(), state=ts.get("opt_critic"), **adam)
        replay_buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(cfg.optim.buffer_size), batch_size=cfg.optim.batch_size
        )
        if train_state is not None:
            loss.load_state_dict(ts["loss"])
            if ts.get("replay") is not None:
                path = str(cfg.checkpoint.resume)
                restore_replay(replay_buffer, ts["replay"], bookkeeping=bookkeeping, path=path)
        learner = cls(
            TD3Update(loss, updater, opt_actor, opt_critic, compile=compile_update),
            replay_buffer,
            actor=actor,
            obs_dim=obs_dim,
            action_spec=action_spec,
            network=network,
            updates_per_batch=int(cfg.collector.frames_per_batch * cfg.optim.utd_ratio),
            policy_update_delay=cfg.loss.policy_update_delay,
            init_random_frames=cfg.collector.init_random_frames,
            save_buffer=cfg.checkpoint.save_buffer,
            updates=int(ts.get("updates", 0)),
        )
        learner.explore = explore
        return learner

    def learn(self, batch: TensorDictBase, frames: int) -> dict[str, float]:
        self.replay_buffer.extend(batch.reshape(-1))
        metrics: dict[str, float] = {}
        if frames >= self.init_random_frames:
            q_losses, a_losses = [], []
            for _ in range(self.updates_per_batch):
                self.updates += 1
                sample = self.replay_buffer.sample()
                q_losses.append(self.update.critic_step(sample))
                if self.updates % self.policy_update_delay == 0:
                    a_losses.append(self.update.actor_step(sample))
            metrics["train/q_loss"] = torch.stack(q_losses).mean().item()
            if a_losses:
                metrics["train/a_loss"] = torch.stack(a_losses).mean().item()
        metrics.update(guard_metrics(batch, self.relax))
        return metrics

    def eval_policy(self):
        return self.actor

    def checkpoint_fields(self) -> dict[str, Any]:
        q_params = self.loss.qvalue_network_params.detach().flatten_keys(".")
        return {
            "obs_dim": self.obs_dim,
            "action_low": self.action_spec.space.low,
            "action_high": self.action_spec.space.high,
            "network": self.network,
            "weights": {"actor": self.actor.state_dict(), "qvalue": {k: v.clone() for k, v in q_params.items()}},
        }

    def train_state(self, *, full: bool) -> dict[str, Any]:
        return {
            "loss": self.loss.state_dict(),
            "opt_actor": self.update.actor_optimizer.state_dict(),
            "opt_critic": self.update.critic_optimizer.state_dict(),
            "replay": replay_state(self.replay_buffer) if full and self.save_buffer else None,
        }
