"""PPO-Lagrangian's side of the training loop: PPO's learner with a cost value head and the multiplier."""

from __future__ import annotations

import math
from typing import Any

import torch
from tensordict import TensorDictBase

from torchrl_multicalf.agents import make_ppo_value
from torchrl_multicalf.agents.checkpoint import CheckpointError
from torchrl_multicalf.objectives import LagrangeMultiplier, PPOLagrangianLoss, TerminalCost, TimeFraction
from torchrl_multicalf.training.ppo_learner import PPOLearner

__all__ = ["PPOLagrangianLearner"]


class PPOLagrangianLearner(PPOLearner):
    r"""PPO under the constraint :math:`P(\text{an episode ends outside the goal set}) \le \epsilon`, for a
    :class:`~torchrl_multicalf.training.loop.TrainingLoop`.

    :class:`~torchrl_multicalf.training.ppo_learner.PPOLearner` with
    :class:`~torchrl_multicalf.objectives.PPOLagrangianLoss` for its loss: a cost value head beside the reward's
    (the same network sizes), the cost's GAE with :math:`\gamma_C = 1` written with the reward's at every epoch, and
    the multiplier :math:`\lambda` stepped once per batch, before its epochs, from the mean cost of the episodes that
    end in it (:meth:`~torchrl_multicalf.objectives.PPOLagrangianLoss.episode_cost`, computed once per batch). The
    env must write the terminal cost (:class:`~torchrl_multicalf.objectives.TerminalCost`) and, as published, the
    time fraction (:class:`~torchrl_multicalf.objectives.TimeFraction`): ``scripts/train_ppo.py`` adds both with
    ``constraint.enabled=true``. Besides PPO's metrics it logs ``train/lagrange_multiplier`` (after the step) and
    ``train/episode_cost`` (the constraint's estimate it was stepped with; ``nan`` when no episode ended).

    Its checkpoints are PPO checkpoints (``algo="ppo"``, read by :func:`~torchrl_multicalf.agents.load_ppo`), their
    ``weights`` with the cost head (``"cost_value"``) and ``"constraint"``: the multiplier, the budget and the time
    fraction's horizon, which an evaluation needs to build the actor's input.

    Examples:
        Built from ``conf/ppo_lagrangian_pendulum.yaml`` on Pendulum, whose episodes of 200 steps end outside the
        goal: the multiplier rises by ``lr * (1 - epsilon)`` at the first batch that ends one.

        >>> from hydra import compose, initialize_config_dir
        >>> from torchrl_multicalf.agents.checkpoint import SHIPPED_DIR
        >>> from torchrl_multicalf.envs import make_gym_env
        >>> with initialize_config_dir(str(SHIPPED_DIR.parent / "conf"), version_base="1.3"):
        ...     cfg = compose("ppo_lagrangian_pendulum", ["network.hidden_sizes=[8]", "collector.frames_per_batch=200",
        ...         "loss.mini_batch_size=100", "loss.ppo_epochs=1"])
        >>> env = make_gym_env("Pendulum-v1", num_envs=1, seed=0,
        ...                    extra_transforms=PPOLagrangianLearner.env_transforms(cfg))
        >>> env.observation_spec["observation"].shape   # cos, sin, angular speed, t / T
        torch.Size([4])
        >>> learner = PPOLagrangianLearner.from_config(cfg, env)
        >>> with torch.no_grad():
        ...     batch = env.rollout(200, learner.collect_policy).reshape(-1)
        >>> metrics = learner.learn(batch, frames=200)
        >>> metrics["train/episode_cost"], round(metrics["train/lagrange_multiplier"], 6)
        (1.0, 0.095)
    """

    #: The time fraction's horizon :math:`T` (the env's ``max_episode_steps``).
    horizon: int = 0

    @classmethod
    def env_transforms(cls, cfg) -> list:
        """What the learner needs of the env, in order: the terminal cost on the goal box of ``constraint``
        (:class:`~torchrl_multicalf.objectives.TerminalCost`), then ``t / T`` appended to the observation
        (:class:`~torchrl_multicalf.objectives.TimeFraction`, ``T = env.max_episode_steps``)."""
        box = (tuple(cfg.constraint.goal_center), tuple(cfg.constraint.goal_half_widths))
        return [
            TerminalCost(box=box),
            TimeFraction(int(cfg.env.max_episode_steps), step_count_key="time_step_count"),
        ]

    @property
    def loss(self) -> PPOLagrangianLoss:
        """The PPO-Lagrangian loss (the update's)."""
        loss = self.update.loss
        assert isinstance(loss, PPOLagrangianLoss)
        return loss

    @classmethod
    def make_loss(cls, cfg, actor, value, *, obs_dim: int, obs_key: str, network: dict[str, Any]):
        """``(PPOLagrangianLoss, reward GAE)`` of ``conf/ppo.yaml``'s ``loss`` keys and the ``constraint`` keys."""
        c = cfg.constraint
        cost_value = make_ppo_value(obs_dim, observation_key=obs_key, out_key="cost_state_value", **network)
        multiplier = LagrangeMultiplier(c.epsilon, lr=c.multiplier_lr, lambda_max=c.multiplier_max)
        loss = PPOLagrangianLoss(
            actor,
            value,
            cost_value,
            multiplier=multiplier,
            cost_lmbda=c.cost_gae_lambda,
            clip_epsilon=cfg.loss.clip_epsilon,
            critic_coeff=cfg.loss.critic_coeff,
            entropy_coeff=cfg.loss.entropy_coeff,
            loss_critic_type=cfg.loss.loss_critic_type,
            normalize_advantage=True,
        )
        loss.make_value_estimator(gamma=cfg.loss.gamma, lmbda=cfg.loss.gae_lambda, average_gae=False, vectorized=True)
        return loss, loss.value_estimator

    @classmethod
    def from_config(cls, cfg, env, *, train_state: dict[str, Any] | None = None, weights: dict | None = None):
        """As :meth:`PPOLearner.from_config <torchrl_multicalf.training.ppo_learner.PPOLearner.from_config>`, with
        the cost head and the multiplier restored from a checkpoint's ``weights`` and ``train_state``."""
        if "constraint" not in cfg or not cfg.constraint.enabled:
            raise ValueError("PPOLagrangianLearner needs constraint.enabled=true (the config's constraint block).")
        learner = super().from_config(cfg, env, train_state=train_state, weights=weights)
        assert isinstance(learner, PPOLagrangianLearner)
        learner.horizon = int(cfg.env.max_episode_steps)
        if train_state is not None:
            assert weights is not None
            if "cost_value" not in weights or "multiplier" not in train_state:
                raise CheckpointError(
                    f"checkpoint {str(cfg.checkpoint.resume)!r} holds no cost value head or multiplier: it was not "
                    "trained with constraint.enabled=true; resume it without the constraint."
                )
            learner.loss.cost_critic_network.load_state_dict(weights["cost_value"])
            learner.loss.multiplier.load_state_dict(train_state["multiplier"])
        return learner

    def learn(self, batch: TensorDictBase, frames: int) -> dict[str, float]:
        estimate = self.loss.episode_cost(batch)  # once: it is the logged estimate and the multiplier's step
        multiplier = float(self.loss.multiplier()) if estimate is None else self.loss.multiplier.update(estimate)
        metrics = super().learn(batch, frames)
        metrics["train/lagrange_multiplier"] = multiplier
        metrics["train/episode_cost"] = math.nan if estimate is None else float(estimate)
        return metrics

    def checkpoint_fields(self) -> dict[str, Any]:
        fields = super().checkpoint_fields()
        mult = self.loss.multiplier
        fields["weights"]["cost_value"] = self.loss.cost_critic_network.state_dict()
        fields["weights"]["constraint"] = {
            "multiplier": float(mult()),
            "epsilon": float(mult.epsilon),
            "time_horizon": self.horizon,
        }
        return fields

    def train_state(self, *, full: bool) -> dict[str, Any]:
        return {**super().train_state(full=full), "multiplier": self.loss.multiplier.state_dict()}

    @torch.no_grad()
    def multiplier(self) -> float:
        """The multiplier :math:`\\lambda` now."""
        return float(self.loss.multiplier())
