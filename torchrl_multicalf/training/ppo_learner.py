"""PPO's side of the training loop: advantages, epochs of minibatches, the observation statistics, its checkpoint."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictSequential
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.data.replay_buffers.samplers import SamplerWithoutReplacement
from torchrl.envs import TransformedEnv, VecNorm

from torchrl_multicalf.agents import make_ppo_actor, make_ppo_loss, make_ppo_value
from torchrl_multicalf.agents.checkpoint import CheckpointError
from torchrl_multicalf.agents.observation_normalizer import ObservationNormalizer
from torchrl_multicalf.agents.running_normalizer import RunningObservationNormalizer
from torchrl_multicalf.training.helpers import make_adam
from torchrl_multicalf.training.ppo_update import LOSS_KEYS, PPOUpdate

__all__ = ["NORMALIZED", "PPOLearner", "frozen_norm", "vecnorm_of"]

NORMALIZED = "observation_normalized"  # what the actor and value read when the policy normalises


def vecnorm_of(env) -> VecNorm | None:
    """The ``VecNorm`` among ``env``'s transforms, or ``None``.

    Examples:
        >>> from torchrl_multicalf.testing import MockEnv
        >>> vecnorm_of(MockEnv([3])) is None
        True
    """
    if not isinstance(env, TransformedEnv):  # env.bookkeeping=false without VecNorm: no transforms at all
        return None
    for t in env.transform:
        if isinstance(t, VecNorm):
            return t
    return None


def frozen_norm(norm: VecNorm | RunningObservationNormalizer | None, *, clip: float) -> dict[str, Any] | None:
    """The statistics a checkpoint ships (``load_ppo`` puts them in front of the actor and the value).

    Examples:
        >>> norm = RunningObservationNormalizer(2)
        >>> frozen = frozen_norm(norm, clip=10.0)
        >>> frozen["loc"].tolist(), frozen["scale"].tolist(), frozen["clip"]
        ([0.0, 0.0], [1.0, 1.0], 10.0)
    """
    if norm is None:
        return None
    if isinstance(norm, RunningObservationNormalizer):
        loc, scale = norm.loc, norm.scale
    else:
        loc, scale = norm.loc["observation"], norm.scale["observation"]
    return {"loc": loc.detach().clone().float(), "scale": scale.detach().clone().float(), "clip": float(clip)}


class PPOLearner:
    """PPO (``ClipPPOLoss``, ``GAE``) on each collected batch, for a
    :class:`~torchrl_multicalf.training.loop.TrainingLoop`.

    Per batch: ``ppo_epochs`` epochs, each estimating the advantages afresh and taking ``minibatches`` steps on
    minibatches drawn without replacement, with the learning rate annealed linearly to 0 over ``total_updates``
    when ``anneal_lr``. Observations are normalised by ``VecNorm`` on the env or by a
    :class:`~torchrl_multicalf.agents.running_normalizer.RunningObservationNormalizer` in the collection policy
    (``normalizer``), which folds each batch in after the steps; the loop then sends weights and statistics to the
    collector's workers (``sync_weights=True``).

    Args:
        update (PPOUpdate): the gradient step (its loss and optimiser are the learner's).

    Keyword Args:
        actor (ProbabilisticActor): the actor.
        value (ValueOperator): the value network.
        obs_dim (int): the observation size.
        action_spec (TensorSpec): the unbatched action spec.
        network (dict): ``hidden_sizes`` and ``activation``.
        frames_per_batch (int): the collector's batch.
        mini_batch_size (int): the minibatch.
        ppo_epochs (int): epochs per batch.
        lr (float): the initial learning rate.
        anneal_lr (bool): anneal it linearly to 0 over ``total_updates``. Defaults to ``False``.
        total_updates (int): the run's gradient steps. Defaults to ``1``.
        normalizer (RunningObservationNormalizer, optional): the policy's observation statistics. Defaults to
            ``None``.
        vecnorm (VecNorm, optional): the env's. Defaults to ``None``.
        obs_clip (float): the normalised observations' clip. Defaults to ``10.0``.
        updates (int): steps already taken (a resumed run). Defaults to ``0``.

    Examples:
        Built from ``conf/ppo.yaml`` (:meth:`from_config`) on Pendulum:

        >>> from hydra import compose, initialize_config_dir
        >>> from torchrl_multicalf.agents.checkpoint import SHIPPED_DIR
        >>> from torchrl_multicalf.envs import make_gym_env
        >>> with initialize_config_dir(str(SHIPPED_DIR.parent / "conf"), version_base="1.3"):
        ...     cfg = compose("ppo", ["env.name=Pendulum-v1", "network.hidden_sizes=[8]", "env.num_envs=1",
        ...         "collector.frames_per_batch=8", "loss.mini_batch_size=4", "loss.ppo_epochs=2",
        ...         "optim.compile_update=false"])
        >>> env = make_gym_env("Pendulum-v1", num_envs=1, seed=0)
        >>> learner = PPOLearner.from_config(cfg, env)
        >>> with torch.no_grad():
        ...     batch = env.rollout(8, learner.collect_policy).reshape(-1)
        >>> sorted(learner.learn(batch, frames=8))[:2], learner.updates
        (['train/loss_critic', 'train/loss_entropy'], 4)
    """

    algo = "ppo"

    def __init__(
        self,
        update: PPOUpdate,
        *,
        actor,
        value,
        obs_dim: int,
        action_spec,
        network: dict[str, Any],
        frames_per_batch: int,
        mini_batch_size: int,
        ppo_epochs: int,
        lr: float,
        anneal_lr: bool = False,
        total_updates: int = 1,
        normalizer: RunningObservationNormalizer | None = None,
        vecnorm: VecNorm | None = None,
        obs_clip: float = 10.0,
        updates: int = 0,
    ) -> None:
        self.update, self.actor, self.value = update, actor, value
        self.obs_dim, self.action_spec, self.network = int(obs_dim), action_spec, dict(network)
        self.ppo_epochs, self.minibatches = ppo_epochs, frames_per_batch // mini_batch_size
        self.lr, self.anneal_lr, self.total_updates = lr, anneal_lr, total_updates
        self.normalizer, self.vecnorm, self.obs_clip, self.updates = normalizer, vecnorm, obs_clip, updates
        self.buffer = TensorDictReplayBuffer(
            storage=LazyTensorStorage(frames_per_batch), sampler=SamplerWithoutReplacement(), batch_size=mini_batch_size
        )
        #: The policy the collector runs (the actor, behind the running normaliser when the policy normalises).
        self.collect_policy = actor if normalizer is None else TensorDictSequential(normalizer, actor)

    @classmethod
    def from_config(cls, cfg, env, *, train_state: dict[str, Any] | None = None, weights: dict | None = None):
        """The actor, value, loss, optimiser and normaliser of ``conf/ppo.yaml``'s keys for ``env`` (the training
        env: its ``VecNorm`` is found there), restored from a checkpoint's ``train_state`` and ``weights``."""
        in_policy = bool(cfg.env.normalize_observation) and cfg.env.normalizer == "policy"
        obs_key = NORMALIZED if in_policy else "observation"
        action_spec = env.action_spec_unbatched
        obs_dim = env.observation_spec["observation"].shape[-1]
        network = {"hidden_sizes": list(cfg.network.hidden_sizes), "activation": cfg.network.activation}
        actor = make_ppo_actor(obs_dim, action_spec, observation_key=obs_key, **network)
        value = make_ppo_value(obs_dim, observation_key=obs_key, **network)
        normalizer = None
        if in_policy:  # the statistics live in the collection policy; the learner updates them per batch
            normalizer = RunningObservationNormalizer(
                obs_dim, decay=cfg.env.vecnorm_decay, eps=cfg.env.vecnorm_eps, clip=cfg.env.obs_clip, out_key=NORMALIZED
            )
        loss, gae = cls.make_loss(cfg, actor, value, obs_dim=obs_dim, obs_key=obs_key, network=network)
        ts = train_state or {}
        optim = make_adam(
            loss.parameters(), lr=cfg.optim.lr, eps=cfg.optim.adam_eps, fused=cfg.optim.fused, state=ts.get("optim")
        )
        vecnorm = vecnorm_of(env)
        if train_state is not None:
            if weights is None:
                raise ValueError("PPOLearner.from_config: a train_state comes with the checkpoint's weights; got none.")
            actor.load_state_dict(weights["actor"])
            value.load_state_dict(weights["value"])
            if vecnorm is not None and ts.get("vecnorm") is not None:
                env.reset()
                vecnorm.load_state_dict(ts["vecnorm"])
            if normalizer is not None:
                if ts.get("normalizer") is None:
                    raise CheckpointError(
                        f"checkpoint {str(cfg.checkpoint.resume)!r} was trained with env.normalizer=env (VecNorm "
                        "statistics); resume it with env.normalizer=env."
                    )
                normalizer.load_state_dict(ts["normalizer"])
        minibatches = cfg.collector.frames_per_batch // cfg.loss.mini_batch_size
        batches = cfg.collector.total_frames // cfg.collector.frames_per_batch
        return cls(
            PPOUpdate(loss, optim, gae, max_grad_norm=cfg.optim.max_grad_norm, compile=cfg.optim.compile_update),
            actor=actor,
            value=value,
            obs_dim=obs_dim,
            action_spec=action_spec,
            network=network,
            frames_per_batch=cfg.collector.frames_per_batch,
            mini_batch_size=cfg.loss.mini_batch_size,
            ppo_epochs=cfg.loss.ppo_epochs,
            lr=cfg.optim.lr,
            anneal_lr=cfg.optim.anneal_lr,
            total_updates=batches * cfg.loss.ppo_epochs * minibatches,
            normalizer=normalizer,
            vecnorm=vecnorm,
            obs_clip=float(cfg.env.obs_clip),
            updates=int(ts.get("updates", 0)),
        )

    @classmethod
    def make_loss(cls, cfg, actor, value, *, obs_dim: int, obs_key: str, network: dict[str, Any]):
        """``(loss, advantage estimator)`` of ``conf/ppo.yaml``'s ``loss`` keys
        (:func:`~torchrl_multicalf.agents.make_ppo_loss`)."""
        return make_ppo_loss(
            actor,
            value,
            gamma=cfg.loss.gamma,
            gae_lambda=cfg.loss.gae_lambda,
            clip_epsilon=cfg.loss.clip_epsilon,
            critic_coeff=cfg.loss.critic_coeff,
            entropy_coeff=cfg.loss.entropy_coeff,
            loss_critic_type=cfg.loss.loss_critic_type,
        )

    def learn(self, batch: TensorDictBase, frames: int) -> dict[str, float]:
        if self.normalizer is not None:  # with the statistics the batch was collected with
            batch.set(("next", NORMALIZED), self.normalizer.normalize(batch.get(("next", "observation"))))
        losses = []
        for _ in range(self.ppo_epochs):
            batch = self.update.estimate(batch)
            self.buffer.extend(batch.reshape(-1))
            for _ in range(self.minibatches):
                if self.anneal_lr:
                    self.update.set_lr(self.lr * max(0.0, 1.0 - self.updates / self.total_updates))
                self.updates += 1
                losses.append(self.update(self.buffer.sample()))
        stacked: TensorDictBase = torch.stack(losses)  # type: ignore[arg-type]  # TensorDicts stack to one
        metrics = {f"train/{key}": stacked[key].mean().item() for key in sorted({*LOSS_KEYS, *stacked.keys()})}
        metrics["train/lr"] = self.update.lr
        if self.normalizer is not None:  # then fold the batch in (the loop sends the statistics to the workers)
            self.normalizer.update(batch.get("observation"))
        return metrics

    def eval_policy(self):
        """The actor as Multi-CALF will run it: raw observations, the normalisation in front (the running one, not
        updated by evaluation, or ``VecNorm``'s statistics frozen)."""
        if self.normalizer is not None:
            return self.collect_policy
        norm = frozen_norm(self.vecnorm, clip=self.obs_clip)
        if norm is None:
            return self.actor
        normalizer = ObservationNormalizer(norm["loc"], norm["scale"], clip=norm["clip"], out_key="observation")
        return TensorDictSequential(normalizer, self.actor)

    def checkpoint_fields(self) -> dict[str, Any]:
        norm = self.normalizer if self.normalizer is not None else self.vecnorm
        return {
            "obs_dim": self.obs_dim,
            "action_low": self.action_spec.space.low,
            "action_high": self.action_spec.space.high,
            "network": self.network,
            "weights": {"actor": self.actor.state_dict(), "value": self.value.state_dict()},
            "obs_norm": frozen_norm(norm, clip=self.obs_clip),
        }

    def train_state(self, *, full: bool) -> dict[str, Any]:
        return {
            "optim": self.update.optimizer.state_dict(),
            "vecnorm": self.vecnorm.state_dict() if self.vecnorm is not None else None,
            "normalizer": self.normalizer.state_dict() if self.normalizer is not None else None,
        }
