"""A controller's value function, fitted to its own discounted returns: the alternative's critic for Multi-CALF."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import EnvBase
from torchrl.envs.utils import ExplorationType, set_exploration_type

from torchrl_multicalf.agents.ppo import make_ppo_value

__all__ = ["FittedValue", "discounted_returns", "fit_value"]


def discounted_returns(reward: torch.Tensor, done: torch.Tensor, gamma: float) -> tuple[torch.Tensor, torch.Tensor]:
    r"""The discounted return :math:`G_t = \sum_k \gamma^k r_{t+k}` of every step of ``[N, T, 1]`` rollouts, each
    episode's sum stopping at its own end (``done``), and whether the step's episode ended within the rollout.

    A step whose episode the rollout cut off (no ``done`` after it) has a truncated sum: the mask leaves it out.

    Examples:
        >>> reward = torch.ones(1, 4, 1)
        >>> done = torch.tensor([[[False], [True], [False], [False]]])   # one episode of 2 steps, one cut off
        >>> g, ended = discounted_returns(reward, done, 0.5)
        >>> g.flatten().tolist(), ended.flatten().tolist()
        ([1.5, 1.0, 1.5, 1.0], [True, True, False, False])
    """
    returns = torch.zeros_like(reward)
    ended = torch.zeros_like(done)
    running = torch.zeros_like(reward[:, 0])
    finished = torch.zeros_like(done[:, 0])
    for t in range(reward.shape[1] - 1, -1, -1):
        running = torch.where(done[:, t], 0.0, running)
        finished = finished | done[:, t]
        running = reward[:, t] + gamma * running
        returns[:, t] = running
        ended[:, t] = finished
    return returns, ended


@dataclass
class FittedValue:
    """A fitted value and how well it fits (``r2`` and ``rmse`` on the held-out tenth of the visited states).

    Attributes:
        value (TensorDictModuleBase): ``observation -> "state_value"``, in return units.
        stats (dict): ``validation_r2``, ``validation_rmse``, ``samples``, ``return_mean``, ``return_std``, ``gamma``.
    """

    value: TensorDictModuleBase
    stats: dict[str, Any]


def fit_value(
    env: EnvBase,
    controller: TensorDictModuleBase,
    *,
    gamma: float,
    max_episode_steps: int,
    rounds: int = 8,
    hidden_sizes: tuple[int, ...] | list[int] = (64, 64),
    activation: str = "tanh",
    lr: float = 1e-3,
    epochs: int = 100,
    batch_size: int = 1024,
) -> FittedValue:
    r"""Fits :math:`V_a(s)` to a controller's own discounted Monte-Carlo returns on ``env``'s start distribution.

    ``rounds`` rollouts of ``max_episode_steps`` steps on the (batched) ``env``, deterministic actions; every step
    whose episode ends within the rollout gets its discounted return (:func:`discounted_returns`); an MLP
    (:func:`~torchrl_multicalf.agents.make_ppo_value`) regresses on 90% of them for ``epochs`` passes (Adam,
    targets standardised, the scale folded back into the last layer, so the module outputs returns), and the
    other 10% give the fit's :math:`R^2` and RMSE. Seed torch first for a reproducible fit.

    **Which discount.** Multi-CALF compares the alternative's value with the base's critic along the same
    trajectory (improvements over the best-seen values), so fit with the base critic's discount: TD3 and
    ``scripts/train_td3.py`` use 0.99; the control tasks' SB3 PPO bases were trained with 0.98, so their
    fallback values ship at 0.98 (``checkpoints/fallback_values/``) and Pendulum's TD3 pair at 0.99
    (``checkpoints/pendulum-v1/energy_value.pt``).

    Args:
        env (EnvBase): a batched TorchRL env (e.g. :func:`~torchrl_multicalf.envs.make_gym_env` with ``num_envs``).
        controller (TensorDictModuleBase): reads ``"observation"``, writes ``"action"``.

    Keyword Args:
        gamma (float): the discount, in ``(0, 1]``.
        max_episode_steps (int): the length of each rollout.
        rounds (int): rollouts to collect. Defaults to ``8``.
        hidden_sizes (sequence of int): the MLP's widths. Defaults to ``(64, 64)``.
        activation (str): ``"relu"``, ``"tanh"`` or ``"elu"``. Defaults to ``"tanh"``.
        lr (float): Adam's learning rate. Defaults to ``1e-3``.
        epochs (int): passes over the training states. Defaults to ``100``.
        batch_size (int): regression minibatch. Defaults to ``1024``.

    Examples:
        >>> from torchrl_multicalf.controllers import EnergySwingUpController
        >>> from torchrl_multicalf.envs import make_gym_env
        >>> _ = torch.manual_seed(0)
        >>> env = make_gym_env("Pendulum-v1", num_envs=8, seed=0, max_episode_steps=200)
        >>> fitted = fit_value(env, EnergySwingUpController(), gamma=0.99, max_episode_steps=200, rounds=1, epochs=50)
        >>> fitted.stats["samples"], fitted.stats["gamma"], fitted.stats["validation_r2"] > 0.5
        (1600, 0.99, True)
    """
    if not 0.0 < gamma <= 1.0:
        raise ValueError(f"gamma must be in (0, 1] (the base critic's discount, e.g. 0.99 for TD3); got {gamma!r}.")
    if rounds < 1 or max_episode_steps < 1:
        raise ValueError(f"rounds and max_episode_steps must be >= 1; got {rounds} and {max_episode_steps}.")
    obs, ret = [], []
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        for _ in range(rounds):
            ro = env.rollout(max_episode_steps, controller, break_when_any_done=False)
            g, ended = discounted_returns(ro["next", "reward"], ro["next", "done"], gamma)
            keep = ended[..., 0]
            obs.append(ro["observation"][keep])
            ret.append(g[keep])
    x, y = torch.cat(obs), torch.cat(ret)
    if x.shape[0] < 10:
        raise ValueError(
            f"only {x.shape[0]} states of episodes that ended within max_episode_steps={max_episode_steps}; raise it "
            "to the env's horizon (episodes cut off by the rollout have no return)."
        )
    value = make_ppo_value(x.shape[-1], hidden_sizes=list(hidden_sizes), activation=activation)
    torch.nn.init.zeros_(value.module[-1].bias)
    opt = torch.optim.Adam(value.parameters(), lr=lr)
    n = x.shape[0]
    perm = torch.randperm(n)
    split = int(0.9 * n)
    train, valid = perm[:split], perm[split:]
    y_mean, y_std = y[train].mean(), y[train].std()
    for _ in range(epochs):
        order = train[torch.randperm(train.numel())]
        for i in range(0, order.numel(), batch_size):
            idx = order[i : i + batch_size]
            loss = ((value.module(x[idx]) * y_std + y_mean - y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():  # fold the target normalisation into the last layer: the module returns returns
        last = value.module[-1]
        last.weight.mul_(y_std)
        last.bias.mul_(y_std).add_(y_mean)
        resid = value.module(x[valid]) - y[valid]
        r2 = 1 - float((resid**2).mean() / y[valid].var())
    stats = {
        "validation_r2": r2,
        "validation_rmse": float(resid.pow(2).mean().sqrt()),
        "samples": int(n),
        "return_mean": float(y.mean()),
        "return_std": float(y.std()),
        "gamma": gamma,
    }
    return FittedValue(value.eval(), stats)
