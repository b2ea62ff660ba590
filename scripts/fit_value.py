"""Fit a controller's value function to its own discounted returns.

Collects ``env.num_envs * env.rounds`` episodes of the controller ``env.controller`` (by default
:class:`EnergySwingUpController` on ``Pendulum-v1``) from the env's own start distribution, computes the
discounted Monte-Carlo return of every visited state (truncated at the episode end), and regresses a
small MLP on them. The result is a checkpoint with the MLP's weights and the fit statistics;
:func:`torchrl_multicalf.agents.loaders.load_value` rebuilds the ``ValueOperator``. Run
``python scripts/fit_value.py`` (``--config-name fit_value_control_pendulum`` or
``fit_value_control_cartpole``: the control tasks' fallback values, gamma 0.98).
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from hydra.utils import get_original_cwd
from omegaconf import DictConfig

from torchrl_multicalf.agents import make_ppo_value
from torchrl_multicalf.agents.checkpoint import library_versions, save_checkpoint
from torchrl_multicalf.controllers import CartPoleSwingUpController, EnergySwingUpController
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.experiments.cli import report_errors
from torchrl_multicalf.experiments.training import config_to_dict

#: The controllers ``env.controller`` names.
CONTROLLERS = {"energy_swing_up": EnergySwingUpController, "cartpole_swing_up": CartPoleSwingUpController}


def discounted_returns(reward: torch.Tensor, gamma: float) -> torch.Tensor:
    """``G_t = sum_k gamma^k r_{t+k}`` along the last-but-one dim of ``[N, T, 1]`` rewards."""
    out = torch.zeros_like(reward)
    running = torch.zeros_like(reward[:, 0])
    for t in range(reward.shape[1] - 1, -1, -1):
        running = reward[:, t] + gamma * running
        out[:, t] = running
    return out


@hydra.main(config_path="../conf", config_name="fit_value", version_base="1.3")
@report_errors("fitting")
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(cfg.optim.num_threads)
    torch.manual_seed(cfg.env.seed)
    env = make_gym_env(
        cfg.env.name,
        num_envs=cfg.env.num_envs,
        batch_mode="vector",
        max_episode_steps=cfg.env.max_episode_steps,
        seed=cfg.env.seed,
    )
    if cfg.env.controller not in CONTROLLERS:
        raise ValueError(f"env.controller must be one of {sorted(CONTROLLERS)}; got {cfg.env.controller!r}.")
    ctrl = CONTROLLERS[cfg.env.controller]()
    action_spec = env.action_spec_unbatched
    obs, ret = [], []
    with torch.no_grad():
        for _ in range(cfg.env.rounds):
            ro = env.rollout(cfg.env.max_episode_steps, ctrl)
            obs.append(ro["observation"].reshape(-1, ro["observation"].shape[-1]))
            ret.append(discounted_returns(ro["next", "reward"], cfg.loss.gamma).reshape(-1, 1))
    env.close()
    x, y = torch.cat(obs), torch.cat(ret)
    value = make_ppo_value(x.shape[-1], hidden_sizes=list(cfg.network.hidden_sizes), activation=cfg.network.activation)
    torch.nn.init.zeros_(value.module[-1].bias)
    opt = torch.optim.Adam(value.parameters(), lr=cfg.optim.lr)
    n = x.shape[0]
    perm = torch.randperm(n)
    split = int(0.9 * n)
    tr, va = perm[:split], perm[split:]
    y_mean, y_std = y[tr].mean(), y[tr].std()
    for _ in range(cfg.optim.epochs):
        order = tr[torch.randperm(tr.numel())]
        for i in range(0, order.numel(), cfg.optim.batch_size):
            idx = order[i : i + cfg.optim.batch_size]
            pred = value.module(x[idx]) * y_std + y_mean
            loss = ((pred - y[idx]) ** 2).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
    with torch.no_grad():
        # fold the target normalisation into the last layer so the module returns returns directly
        last = value.module[-1]
        last.weight.mul_(y_std)
        last.bias.mul_(y_std).add_(y_mean)
        pred = value.module(x[va])
        resid = pred - y[va]
        r2 = 1 - float((resid**2).mean() / y[va].var())
    path = Path(get_original_cwd()) / cfg.checkpoint.path
    save_checkpoint(
        path,
        {
            "algo": "value",
            "env_id": cfg.env.name,
            "frames": int(n),
            "obs_dim": int(x.shape[-1]),
            "action_low": action_spec.space.low.to(torch.float32).clone(),
            "action_high": action_spec.space.high.to(torch.float32).clone(),
            "network": {"hidden_sizes": list(cfg.network.hidden_sizes), "activation": cfg.network.activation},
            "weights": {"value": value.state_dict()},
            "fit": {
                "validation_r2": r2,
                "validation_rmse": float(resid.pow(2).mean().sqrt()),
                "samples": int(n),
                "return_mean": float(y.mean()),
                "return_std": float(y.std()),
            },
            "config": config_to_dict(cfg),
            "versions": library_versions(),
        },
    )
    print(
        f"validation R^2 = {r2:.4f}, RMSE = {float(resid.pow(2).mean().sqrt()):.3f} "
        f"(returns mean {float(y.mean()):.2f}, std {float(y.std()):.2f}); wrote {path}"
    )


if __name__ == "__main__":
    main()
