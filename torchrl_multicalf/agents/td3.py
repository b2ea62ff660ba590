"""TD3 actor, twin critics and loss, built the way TorchRL's sota recipe builds them."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict.nn import TensorDictModule, TensorDictSequential
from torch import nn
from torchrl.data import Bounded
from torchrl.modules import MLP, AdditiveGaussianModule, TanhModule, ValueOperator
from torchrl.objectives import SoftUpdate, TD3Loss

__all__ = [
    "ACTIVATIONS",
    "make_td3_actor",
    "make_td3_exploration",
    "make_td3_loss",
    "make_td3_qvalue",
]

ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


def _activation(name: str) -> type[nn.Module]:
    if name not in ACTIVATIONS:
        raise ValueError(f"activation must be one of {sorted(ACTIVATIONS)}; got {name!r}.")
    return ACTIVATIONS[name]


def make_td3_actor(
    obs_dim: int,
    action_spec: Bounded,
    *,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: str = "relu",
    observation_key: str = "observation",
    action_key: str = "action",
    device: torch.device | str | None = None,
) -> TensorDictSequential:
    """Deterministic TD3 actor: an MLP followed by a ``TanhModule`` onto the action bounds.

    Args:
        obs_dim (int): observation size.
        action_spec (Bounded): the env's (unbatched) action spec.

    Keyword Args:
        hidden_sizes (sequence of int): MLP widths. Defaults to ``(256, 256)``.
        activation (str): ``"relu"``, ``"tanh"`` or ``"elu"``. Defaults to ``"relu"``.
        observation_key (str): input key. Defaults to ``"observation"``.
        action_key (str): output key. Defaults to ``"action"``.
        device (torch.device, optional): parameter device. Defaults to ``None``.

    Examples:
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-1.0, 1.0, shape=(3,))
        >>> actor = make_td3_actor(11, spec, hidden_sizes=(8,))
        >>> from tensordict import TensorDict
        >>> actor(TensorDict(observation=torch.zeros(11)))["action"].shape
        torch.Size([3])
    """
    action_dim = action_spec.shape[-1]
    mlp = MLP(
        in_features=obs_dim,
        out_features=action_dim,
        num_cells=list(hidden_sizes),
        activation_class=_activation(activation),
        device=device,
    )
    return TensorDictSequential(
        TensorDictModule(mlp, in_keys=[observation_key], out_keys=["param"]),
        TanhModule(in_keys=["param"], out_keys=[action_key], spec=action_spec),
    )


def make_td3_qvalue(
    obs_dim: int,
    action_dim: int,
    *,
    hidden_sizes: Sequence[int] = (256, 256),
    activation: str = "relu",
    observation_key: str = "observation",
    action_key: str = "action",
    device: torch.device | str | None = None,
) -> ValueOperator:
    """One Q-network ``Q(s, a)`` writing ``"state_action_value"``.

    Args:
        obs_dim (int): observation size.
        action_dim (int): action size.

    Keyword Args:
        hidden_sizes (sequence of int): MLP widths. Defaults to ``(256, 256)``.
        activation (str): activation name. Defaults to ``"relu"``.
        observation_key (str): observation key. Defaults to ``"observation"``.
        action_key (str): action key. Defaults to ``"action"``.
        device (torch.device, optional): parameter device. Defaults to ``None``.

    Examples:
        >>> q = make_td3_qvalue(11, 3, hidden_sizes=(8,))
        >>> q.out_keys
        ['state_action_value']
    """
    mlp = MLP(
        in_features=obs_dim + action_dim,
        out_features=1,
        num_cells=list(hidden_sizes),
        activation_class=_activation(activation),
        device=device,
    )
    return ValueOperator(module=mlp, in_keys=[action_key, observation_key], out_keys=["state_action_value"])


def make_td3_exploration(
    actor: TensorDictSequential, action_spec: Bounded, *, sigma: float = 0.1
) -> TensorDictSequential:
    """Adds TD3's Gaussian exploration noise (inactive under ``DETERMINISTIC``).

    Args:
        actor (TensorDictSequential): the deterministic actor.
        action_spec (Bounded): used to clip the noisy action.

    Keyword Args:
        sigma (float): noise standard deviation. Defaults to ``0.1``.

    Examples:
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-1.0, 1.0, shape=(3,))
        >>> explore = make_td3_exploration(make_td3_actor(11, spec, hidden_sizes=(8,)), spec)
        >>> len(explore)
        2
    """
    noise = AdditiveGaussianModule(spec=action_spec, sigma_init=1.0, sigma_end=1.0, mean=0.0, std=float(sigma))
    return TensorDictSequential(actor, noise)


# the critic losses TorchRL's distance_loss knows (torchrl.objectives.utils)
_LOSS_FUNCTIONS = ("l2", "l1", "smooth_l1")


def make_td3_loss(
    actor: TensorDictSequential,
    qvalue: ValueOperator,
    action_spec: Bounded,
    *,
    gamma: float = 0.99,
    loss_function: str = "l2",
    policy_noise: float = 0.2,
    noise_clip: float = 0.5,
    polyak: float = 0.995,
    deactivate_vmap: bool = True,
) -> tuple[TD3Loss, SoftUpdate]:
    """``TD3Loss`` with twin critics and its ``SoftUpdate`` target updater.

    Note that the loss holds *copies* of the critic parameters (``loss.qvalue_network_params``);
    :class:`~torchrl_multicalf.TwinQValue` reads the trained ones from there.

    Args:
        actor (TensorDictSequential): the deterministic actor.
        qvalue (ValueOperator): one Q-network, replicated twice by the loss.
        action_spec (Bounded): action bounds for the target policy smoothing.

    Keyword Args:
        gamma (float): discount. Defaults to ``0.99``.
        loss_function (str): critic regression loss: ``"l2"``, ``"l1"`` or ``"smooth_l1"`` (TorchRL's
            ``distance_loss``; ``ValueError`` otherwise, here rather than at the first update). Defaults to ``"l2"``.
        policy_noise (float): target smoothing noise. Defaults to ``0.2``.
        noise_clip (float): its clip. Defaults to ``0.5``.
        polyak (float): target averaging factor (``eps`` of ``SoftUpdate``). Defaults to ``0.995``.
        deactivate_vmap (bool): evaluate the twin critics one after the other instead of through
            ``torch.vmap`` (TorchRL's ``TD3Loss`` option; the same values; one measurement here found 12%
            faster updates, ``benchmarks/bench_td3_update.py`` found the two within 3%). Defaults to ``True``.

    Examples:
        >>> from torchrl.data import Bounded
        >>> spec = Bounded(-1.0, 1.0, shape=(3,))
        >>> actor = make_td3_actor(11, spec, hidden_sizes=(8,))
        >>> loss, updater = make_td3_loss(actor, make_td3_qvalue(11, 3, hidden_sizes=(8,)), spec)
        >>> loss.qvalue_network_params["module", "0", "weight"].shape
        torch.Size([2, 8, 14])
    """
    if loss_function not in _LOSS_FUNCTIONS:
        raise ValueError(
            f"make_td3_loss: loss_function must be one of {', '.join(map(repr, _LOSS_FUNCTIONS))}; "
            f"got {loss_function!r}."
        )
    loss = TD3Loss(
        actor_network=actor,
        qvalue_network=qvalue,
        num_qvalue_nets=2,
        loss_function=loss_function,
        delay_actor=True,
        delay_qvalue=True,
        action_spec=action_spec,
        policy_noise=policy_noise,
        noise_clip=noise_clip,
        deactivate_vmap=deactivate_vmap,
    )
    loss.make_value_estimator(gamma=gamma)
    updater = SoftUpdate(loss, eps=polyak)
    return loss, updater
