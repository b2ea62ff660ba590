"""Rebuild ready ``(actor, value)`` modules from a training checkpoint."""

from __future__ import annotations

import functools
import os
from typing import Any, Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase, TensorDictSequential
from torchrl.data import Bounded
from torchrl.envs import EnvBase, TransformedEnv

from torchrl_multicalf.agents.checkpoint import CheckpointError, read_checkpoint
from torchrl_multicalf.agents.observation_normalizer import ObservationNormalizer
from torchrl_multicalf.agents.ppo import make_ppo_actor, make_ppo_value
from torchrl_multicalf.agents.td3 import make_td3_actor, make_td3_qvalue
from torchrl_multicalf.modules.twin_q_value import TwinQValue

__all__ = ["load_ppo", "load_td3", "load_value"]

NORMALIZED_KEY = "observation_normalized"


def _action_spec(payload: dict) -> Bounded:
    low, high = payload["action_low"], payload["action_high"]
    return Bounded(low, high, shape=low.shape)


def _load_state(module: torch.nn.Module, state: dict, path: os.PathLike | str, what: str) -> None:
    try:
        module.load_state_dict(state)
    except (RuntimeError, KeyError) as err:
        raise CheckpointError(
            f"checkpoint {str(path)!r}: the {what} weights do not fit the network described by "
            f"its 'network' entry: {err}"
        ) from err


def _env_label(env: EnvBase) -> str:
    """The env's Gymnasium id when it has one (a plain or transformed ``GymEnv``/``GymWrapper``), else its class."""
    base = env.base_env if isinstance(env, TransformedEnv) else env
    try:  # read __dict__: a batched env forwards attribute reads to its sub-envs
        spec = getattr(base.__dict__.get("_env"), "spec", None)
        if spec is not None and getattr(spec, "id", None):
            return str(spec.id)
        makers = base.__dict__.get("create_env_fn")  # a batched env of make_gym_env's factories
        maker = makers[0] if isinstance(makers, list) and makers else None
        if isinstance(maker, functools.partial) and maker.args and isinstance(maker.args[0], str):
            return f"{maker.args[0]} ({type(base).__name__})"
    except Exception:  # an env we cannot look into is named by its class
        pass
    return type(base).__name__


def _check_env(payload: dict, path: os.PathLike | str, env: EnvBase | None) -> None:
    """``CheckpointError`` naming the checkpoint, its env and the env given when their observation or action sizes
    differ (a Hopper-v5 checkpoint in a Walker2d-v5 env)."""
    if env is None:
        return
    obs_spec = env.observation_spec.get("observation", None)
    obs = int(obs_spec.shape[-1]) if obs_spec is not None and len(obs_spec.shape) else None
    act = int(env.action_spec.shape[-1]) if len(env.action_spec.shape) else None
    trained_obs, trained_act = int(payload["obs_dim"]), int(payload["action_low"].shape[-1])
    if (obs, act) != (trained_obs, trained_act):
        raise CheckpointError(
            f"checkpoint {str(path)!r} was trained on {payload['env_id']} (observation size {trained_obs}, action "
            f"size {trained_act}); the env given, {_env_label(env)}, has observation size {obs} and action size "
            f"{act}. Load a checkpoint trained on this env, or build the env the checkpoint was trained on."
        )


class _ObservationCheck:
    """A forward pre-hook: the observation a loaded module is called with has the checkpoint's size and float32.

    A hook, not a module in the chain, so the module's structure and state dict stay as they were; the check is on
    static shapes and dtypes, so a compiled policy pays nothing for it.
    """

    def __init__(self, payload: dict, path: os.PathLike | str, role: str) -> None:
        self.obs_dim, self.env_id, self.path, self.role = int(payload["obs_dim"]), payload["env_id"], str(path), role

    def __call__(self, module, args, kwargs=None):
        td = args[0] if args else None
        if not isinstance(td, TensorDictBase):
            return None
        obs = td.get("observation", None)
        if obs is None:
            return None
        if obs.dim() == 0 or obs.shape[-1] != self.obs_dim or obs.dtype != torch.float32:
            raise ValueError(
                f"the {self.role} of checkpoint {self.path!r} (trained on {self.env_id}) takes observations of "
                f"shape [*batch, {self.obs_dim}] in float32; it got {list(obs.shape)} in {obs.dtype}. Build the env "
                "with torchrl_multicalf.envs.make_gym_env (float32, no trailing dims), or cast and reshape the "
                "observation."
            )
        return None


def _checked(module: TensorDictModuleBase, payload: dict, path: os.PathLike | str, role: str) -> TensorDictModuleBase:
    module.register_forward_pre_hook(_ObservationCheck(payload, path, role))
    return module


def _weights(payload: dict, path: os.PathLike | str, *names: str) -> list[dict]:
    weights = payload["weights"]
    missing = [n for n in names if n not in weights]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks weights {missing}.")
    return [weights[n] for n in names]


def load_td3(
    path: str | os.PathLike,
    *,
    reduce: Literal["min", "mean", "max"] = "min",
    env: EnvBase | None = None,
    device: torch.device | str | None = None,
    **checks: Any,
) -> tuple[TensorDictSequential, TwinQValue]:
    """Loads a TD3 checkpoint as ``(actor, value)``, ready for :class:`~torchrl_multicalf.MultiCALFModule`.

    The actor is deterministic (``"observation"`` -> ``"action"``); the value is
    :class:`~torchrl_multicalf.TwinQValue` over the trained twin critics.

    Args:
        path (path-like): a checkpoint written by ``scripts/train_td3.py``.

    Keyword Args:
        reduce (str): how the twin critics are combined. Defaults to ``"min"``.
        env (EnvBase, optional): the env the agent will act in: its observation and action sizes must be the
            checkpoint's, else a ``CheckpointError`` names the checkpoint, its env and this one. Defaults to
            ``None`` (not checked).
        device (torch.device, optional): where to put the modules. Defaults to ``None`` (CPU).
        **checks: ``sha256``, ``env_id``, ``obs_dim``, ``action_dim``: see
            :func:`~torchrl_multicalf.agents.checkpoint.read_checkpoint`; a mismatch raises a
            ``CheckpointError`` that names what the checkpoint was trained for.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl_multicalf.envs import make_gym_env
        >>> load_td3("checkpoints/hopper-v5/td3.pt", env=make_gym_env("Pendulum-v1"))
        Traceback (most recent call last):
        ...
        torchrl_multicalf.agents.checkpoint.CheckpointError: checkpoint 'checkpoints/hopper-v5/td3.pt' was trained \
on Hopper-v5 (observation size 11, action size 3); the env given, Pendulum-v1, has observation size 3 and action \
size 1. Load a checkpoint trained on this env, or build the env the checkpoint was trained on.
        >>> actor, value = load_td3("checkpoints/hopper-v5/td3.pt")
        >>> td = actor(TensorDict(observation=torch.zeros(2, 11), batch_size=[2]))
        >>> td["action"].shape, value(td)["state_action_value"].shape
        (torch.Size([2, 3]), torch.Size([2, 1]))
    """
    payload = read_checkpoint(path, algo="td3", **checks)
    _check_env(payload, path, env)
    spec = _action_spec(payload)
    net = payload["network"]
    actor_sd, q_sd = _weights(payload, path, "actor", "qvalue")
    actor = make_td3_actor(payload["obs_dim"], spec, hidden_sizes=net["hidden_sizes"], activation=net["activation"])
    _load_state(actor, actor_sd, path, "actor")
    n_critics = next(iter(q_sd.values())).shape[0]
    critics = []
    for i in range(n_critics):
        q = make_td3_qvalue(
            payload["obs_dim"],
            spec.shape[-1],
            hidden_sizes=net["hidden_sizes"],
            activation=net["activation"],
        )
        _load_state(q, {k: v[i] for k, v in q_sd.items()}, path, f"critic {i}")
        critics.append(q)
    value = TwinQValue(critics, reduce=reduce)
    actor, value = actor.to(device).eval(), value.to(device).eval()
    return _checked(actor, payload, path, "actor"), _checked(value, payload, path, "critic")


def load_ppo(
    path: str | os.PathLike,
    *,
    env: EnvBase | None = None,
    device: torch.device | str | None = None,
    **checks: Any,
) -> tuple[TensorDictSequential, TensorDictSequential]:
    """Loads a PPO checkpoint as ``(actor, value)``, each carrying its observation normalisation.

    Both read the raw ``"observation"``; an
    :class:`~torchrl_multicalf.agents.observation_normalizer.ObservationNormalizer` with the training's
    frozen ``VecNorm`` statistics writes ``"observation_normalized"`` first. The actor writes
    ``"action"`` (the squashed mean under ``DETERMINISTIC``), the value ``"state_value"``.

    Args:
        path (path-like): a checkpoint written by ``scripts/train_ppo.py``.

    Keyword Args:
        env (EnvBase, optional): the env the agent will act in, checked as by :func:`load_td3`. Defaults to
            ``None`` (not checked).
        device (torch.device, optional): where to put the modules. Defaults to ``None`` (CPU).
        **checks: ``sha256``, ``env_id``, ``obs_dim``, ``action_dim``: see
            :func:`~torchrl_multicalf.agents.checkpoint.read_checkpoint`; a mismatch raises a
            ``CheckpointError`` that names what the checkpoint was trained for.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.envs import ExplorationType, set_exploration_type
        >>> actor, value = load_ppo("checkpoints/hopper-v5/ppo.pt")
        >>> with set_exploration_type(ExplorationType.DETERMINISTIC):
        ...     td = actor(TensorDict(observation=torch.zeros(2, 11), batch_size=[2]))
        >>> td["action"].shape, value(td)["state_value"].shape
        (torch.Size([2, 3]), torch.Size([2, 1]))
    """
    payload = read_checkpoint(path, algo="ppo", **checks)
    _check_env(payload, path, env)
    spec = _action_spec(payload)
    net = payload["network"]
    actor_sd, value_sd = _weights(payload, path, "actor", "value")
    norm = payload.get("obs_norm")
    obs_key = NORMALIZED_KEY if norm is not None else "observation"
    actor_core = make_ppo_actor(
        payload["obs_dim"],
        spec,
        hidden_sizes=net["hidden_sizes"],
        activation=net["activation"],
        observation_key=obs_key,
    )
    _load_state(actor_core, actor_sd, path, "actor")
    value_core = make_ppo_value(
        payload["obs_dim"],
        hidden_sizes=net["hidden_sizes"],
        activation=net["activation"],
        observation_key=obs_key,
    )
    _load_state(value_core, value_sd, path, "value")
    actor_parts: list[TensorDictModuleBase] = [actor_core]
    value_parts: list[TensorDictModuleBase] = [value_core]
    if norm is not None:
        actor_parts.insert(0, ObservationNormalizer(norm["loc"], norm["scale"], clip=norm["clip"]))
        value_parts.insert(0, ObservationNormalizer(norm["loc"], norm["scale"], clip=norm["clip"]))
    actor = TensorDictSequential(*actor_parts)
    value = TensorDictSequential(*value_parts, selected_out_keys=["state_value"])
    actor, value = actor.to(device).eval(), value.to(device).eval()
    return _checked(actor, payload, path, "actor"), _checked(value, payload, path, "critic")


def load_agent(
    path: str | os.PathLike,
    *,
    reduce: Literal["min", "mean", "max"] = "min",
    env: EnvBase | None = None,
    device: torch.device | str | None = None,
    **checks: Any,
) -> tuple[TensorDictModuleBase, TensorDictModuleBase]:
    """Loads a TD3 or a PPO checkpoint as ``(actor, value)``, whichever algorithm it holds.

    For a policy that may take either role (base or alternative), e.g. a ladder snapshot:
    dispatches to :func:`load_td3` (with ``reduce``) or :func:`load_ppo` by the checkpoint's ``algo``.

    Args:
        path (path-like): a checkpoint written by ``scripts/train_td3.py`` or ``scripts/train_ppo.py``.

    Keyword Args:
        reduce (str): TD3's twin-critic reduction, as for :func:`load_td3`. Defaults to ``"min"``.
        env (EnvBase, optional): checked as by :func:`load_td3`. Defaults to ``None``.
        device (torch.device, optional): where to put the modules. Defaults to ``None`` (CPU).
        **checks: as for :func:`load_td3`.

    Raises:
        CheckpointError: as :func:`~torchrl_multicalf.agents.checkpoint.read_checkpoint`, or the file
            holds neither a TD3 nor a PPO agent (e.g. a fitted value).

    Examples:
        >>> actor, value = load_agent("checkpoints/hopper-v5/ppo.pt")
        >>> type(value).__name__, agent_algo("checkpoints/hopper-v5/td3.pt")
        ('TensorDictSequential', 'td3')
    """
    algo = agent_algo(path)
    if algo == "td3":
        return load_td3(path, reduce=reduce, env=env, device=device, **checks)
    if algo == "ppo":
        return load_ppo(path, env=env, device=device, **checks)
    raise CheckpointError(f"checkpoint {str(path)!r} holds a {algo!r} model; load_agent expects 'td3' or 'ppo'.")


def agent_algo(path: str | os.PathLike) -> str:
    """The ``algo`` a checkpoint holds (``"td3"``, ``"ppo"`` or ``"value"``), read with ``weights_only=True``.

    Examples:
        >>> agent_algo("checkpoints/hopper-v5/td3.pt")
        'td3'
    """
    return str(read_checkpoint(path)["algo"])


def load_value(
    path: str | os.PathLike, *, device: torch.device | str | None = None, **checks: Any
) -> TensorDictModuleBase:
    """Loads a value network written by ``scripts/fit_value.py`` (``"observation"`` -> ``"state_value"``).

    Args:
        path (path-like): the checkpoint.

    Keyword Args:
        device (torch.device, optional): where to put the module. Defaults to ``None`` (CPU).
        **checks: as for :func:`load_td3`.

    Examples:
        >>> from tensordict import TensorDict
        >>> value = load_value("checkpoints/pendulum-v1/energy_value.pt")
        >>> up, down = torch.tensor([1.0, 0.0, 0.0]), torch.tensor([-1.0, 0.0, 0.0])
        >>> v = value(TensorDict(observation=torch.stack([up, down]), batch_size=[2]))["state_value"]
        >>> bool(v[0] > v[1])   # upright at rest is worth more than hanging
        True
    """
    payload = read_checkpoint(path, algo="value", **checks)
    net = payload["network"]
    (value_sd,) = _weights(payload, path, "value")
    value = make_ppo_value(payload["obs_dim"], hidden_sizes=net["hidden_sizes"], activation=net["activation"])
    _load_state(value, value_sd, path, "value")
    return value.to(device).eval()
