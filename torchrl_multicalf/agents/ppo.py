"""PPO actor, value network and loss, built the way TorchRL's sota MuJoCo recipe builds them."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import AddStateIndependentNormalScale, TensorDictModule
from torch import nn
from torchrl.data import Bounded
from torchrl.envs import ExplorationType
from torchrl.modules import MLP, ProbabilisticActor, TanhNormal, ValueOperator
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import GAE

from torchrl_multicalf.agents.td3 import _activation

__all__ = ["make_ppo_actor", "make_ppo_loss", "make_ppo_value"]


def _orthogonal_(mlp: nn.Module, gain: float) -> None:
    for layer in mlp.modules():
        if isinstance(layer, nn.Linear):
            nn.init.orthogonal_(layer.weight, gain)
            layer.bias.data.zero_()


def make_ppo_actor(
    obs_dim: int,
    action_spec: Bounded,
    *,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    observation_key: str = "observation",
    action_key: str = "action",
    device: torch.device | str | None = None,
) -> ProbabilisticActor:
    """Gaussian PPO actor squashed by a ``TanhNormal`` onto the action bounds.

    Under ``DETERMINISTIC`` exploration it returns the squashed mean; otherwise it samples and
    writes ``"<action_key>_log_prob"``.

    Args:
        obs_dim (int): observation size.
        action_spec (Bounded): the env's (unbatched) action spec.

    Keyword Args:
        hidden_sizes (sequence of int): MLP widths. Defaults to ``(64, 64)``.
        activation (str): activation name. Defaults to ``"tanh"``.
        observation_key (str): input key. Defaults to ``"observation"``.
        action_key (str): output key. Defaults to ``"action"``.
        device (torch.device, optional): parameter device. Defaults to ``None``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> actor = make_ppo_actor(11, Bounded(-1.0, 1.0, shape=(3,)), hidden_sizes=(8,))
        >>> sorted(actor(TensorDict(observation=torch.zeros(11))).keys())
        ['action', 'action_log_prob', 'loc', 'observation', 'scale']
    """
    action_dim = action_spec.shape[-1]
    mlp = MLP(
        in_features=obs_dim,
        out_features=action_dim,
        num_cells=list(hidden_sizes),
        activation_class=_activation(activation),
        device=device,
    )
    _orthogonal_(mlp, 1.0)
    net = nn.Sequential(mlp, AddStateIndependentNormalScale(action_dim, scale_lb=1e-8, device=device))
    return ProbabilisticActor(
        TensorDictModule(net, in_keys=[observation_key], out_keys=["loc", "scale"]),
        in_keys=["loc", "scale"],
        out_keys=[action_key],
        spec=action_spec,
        distribution_class=TanhNormal,
        distribution_kwargs={
            "low": action_spec.space.low,
            "high": action_spec.space.high,
            "tanh_loc": False,
        },
        return_log_prob=True,
        default_interaction_type=ExplorationType.RANDOM,
    )


def make_ppo_value(
    obs_dim: int,
    *,
    hidden_sizes: Sequence[int] = (64, 64),
    activation: str = "tanh",
    observation_key: str = "observation",
    out_key: str = "state_value",
    device: torch.device | str | None = None,
) -> ValueOperator:
    """PPO state-value network writing ``"state_value"`` (or ``out_key``: ``"cost_state_value"`` for a cost head).

    Args:
        obs_dim (int): observation size.

    Keyword Args:
        hidden_sizes (sequence of int): MLP widths. Defaults to ``(64, 64)``.
        activation (str): activation name. Defaults to ``"tanh"``.
        observation_key (str): input key. Defaults to ``"observation"``.
        out_key (str): output key. Defaults to ``"state_value"``.
        device (torch.device, optional): parameter device. Defaults to ``None``.

    Examples:
        >>> make_ppo_value(11, hidden_sizes=(8,)).out_keys
        ['state_value']
        >>> make_ppo_value(11, hidden_sizes=(8,), out_key="cost_state_value").out_keys
        ['cost_state_value']
    """
    mlp = MLP(
        in_features=obs_dim,
        out_features=1,
        num_cells=list(hidden_sizes),
        activation_class=_activation(activation),
        device=device,
    )
    _orthogonal_(mlp, 0.01)
    return ValueOperator(mlp, in_keys=[observation_key], out_keys=[out_key])


def make_ppo_loss(
    actor: ProbabilisticActor,
    value: ValueOperator,
    *,
    gamma: float = 0.99,
    gae_lambda: float = 0.95,
    clip_epsilon: float = 0.2,
    critic_coeff: float = 0.25,
    entropy_coeff: float = 0.0,
    loss_critic_type: str = "l2",
) -> tuple[ClipPPOLoss, GAE]:
    """``ClipPPOLoss`` with normalised advantages and its ``GAE`` estimator.

    The estimator runs TorchRL's vectorised GAE (``GAE(vectorized=True)``; TorchRL 0.14's default
    is the loop over time steps): the same estimate to float rounding, 4.3x faster on a
    2 x 1,024-frame batch on this project's CPU (2.3 against 10.0 ms; ``scripts/train_ppo.py``
    runs it once per epoch, ten times per batch).

    Args:
        actor (ProbabilisticActor): the PPO actor.
        value (ValueOperator): the value network.

    Keyword Args:
        gamma (float): discount. Defaults to ``0.99``.
        gae_lambda (float): GAE lambda. Defaults to ``0.95``.
        clip_epsilon (float): PPO clip. Defaults to ``0.2``.
        critic_coeff (float): critic loss weight. Defaults to ``0.25``.
        entropy_coeff (float): entropy bonus weight. Defaults to ``0.0``.
        loss_critic_type (str): critic regression loss. Defaults to ``"l2"``.

    Examples:
        >>> from torchrl.data import Bounded
        >>> actor = make_ppo_actor(11, Bounded(-1.0, 1.0, shape=(3,)), hidden_sizes=(8,))
        >>> loss, gae = make_ppo_loss(actor, make_ppo_value(11, hidden_sizes=(8,)))
        >>> type(gae).__name__, gae.vectorized
        ('GAE', True)
    """
    gae = GAE(gamma=gamma, lmbda=gae_lambda, value_network=value, average_gae=False, vectorized=True)
    loss = ClipPPOLoss(
        actor_network=actor,
        critic_network=value,
        clip_epsilon=clip_epsilon,
        loss_critic_type=loss_critic_type,
        entropy_coeff=entropy_coeff,
        critic_coeff=critic_coeff,
        normalize_advantage=True,
    )
    return loss, gae
