"""Fit a controller's value function to its own discounted returns: the alternative's critic for Multi-CALF.

``python scripts/fit_value.py env.name=ENV env.controller=NAME loss.gamma=G checkpoint.path=OUT.pt`` collects
``env.num_envs * env.rounds`` episodes of the controller (any of ``torchrl_multicalf.controllers.CONTROLLERS``,
by default the energy swing-up on ``Pendulum-v1``) from the env's own start distribution, and regresses an MLP on
the discounted return of every visited state (:func:`torchrl_multicalf.agents.value_fit.fit_value`). The
checkpoint holds the weights and the fit statistics; :func:`torchrl_multicalf.agents.load_value` loads it.
**Use the base critic's discount** (``loss.gamma``): 0.99 for this package's TD3, 0.98 for the control tasks' SB3
PPO bases (``--config-name fit_value_control_pendulum`` / ``fit_value_control_cartpole``). ``checkpoint.path`` is
relative to the folder you launch from.
"""

from __future__ import annotations

from pathlib import Path

import hydra
import torch
from hydra.utils import get_original_cwd
from omegaconf import DictConfig

from torchrl_multicalf.agents.checkpoint import library_versions, save_checkpoint
from torchrl_multicalf.agents.value_fit import fit_value
from torchrl_multicalf.cli import config_key, report_errors
from torchrl_multicalf.controllers import make_controller
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.training.helpers import config_to_dict, resolve_path


@hydra.main(config_path="../conf", config_name="fit_value", version_base="1.3")
@report_errors("fitting")
def main(cfg: DictConfig) -> None:
    torch.set_num_threads(cfg.optim.num_threads)
    torch.manual_seed(cfg.env.seed)
    with config_key("env.controller", "name"):
        controller = make_controller(cfg.env.controller)
    env = make_gym_env(
        cfg.env.name,
        num_envs=cfg.env.num_envs,
        batch_mode="vector",
        max_episode_steps=cfg.env.max_episode_steps,
        seed=cfg.env.seed,
    )
    with config_key("loss.gamma", "gamma"):
        fitted = fit_value(
            env,
            controller,
            gamma=cfg.loss.gamma,
            max_episode_steps=cfg.env.max_episode_steps,
            rounds=cfg.env.rounds,
            hidden_sizes=list(cfg.network.hidden_sizes),
            activation=cfg.network.activation,
            lr=cfg.optim.lr,
            epochs=cfg.optim.epochs,
            batch_size=cfg.optim.batch_size,
        )
    action_spec = env.action_spec_unbatched
    env.close()
    path = resolve_path(cfg.checkpoint.path, get_original_cwd())
    save_checkpoint(
        path,
        {
            "algo": "value",
            "env_id": cfg.env.name,
            "frames": fitted.stats["samples"],
            "obs_dim": int(env.observation_spec["observation"].shape[-1]),
            "action_low": action_spec.space.low.to(torch.float32).clone(),
            "action_high": action_spec.space.high.to(torch.float32).clone(),
            "network": {"hidden_sizes": list(cfg.network.hidden_sizes), "activation": cfg.network.activation},
            "weights": {"value": fitted.value.state_dict()},
            "fit": fitted.stats,
            "config": config_to_dict(cfg),
            "versions": library_versions(),
        },
    )
    s = fitted.stats
    print(
        f"validation R^2 = {s['validation_r2']:.4f}, RMSE = {s['validation_rmse']:.3f} (returns mean "
        f"{s['return_mean']:.2f}, std {s['return_std']:.2f}, gamma {s['gamma']}); wrote {Path(path)}"
    )


if __name__ == "__main__":
    main()
