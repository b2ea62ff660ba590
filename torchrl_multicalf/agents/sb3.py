"""Stable-Baselines3 models (TD3, SAC, DDPG, PPO, A2C) as Multi-CALF ``(actor, value)`` branches."""

from __future__ import annotations

import copy
import os
import pickle
from typing import TYPE_CHECKING, Any, Literal

import torch
from tensordict.nn import TensorDictModule, TensorDictModuleBase, TensorDictSequential
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded, Composite, TensorSpec
from torchrl.envs.utils import ExplorationType, exploration_type

from torchrl_multicalf.agents.loaders import NORMALIZED_KEY
from torchrl_multicalf.agents.observation_normalizer import ObservationNormalizer
from torchrl_multicalf.modules.twin_q_value import TwinQValue

if TYPE_CHECKING:
    from stable_baselines3.common.base_class import BaseAlgorithm
    from stable_baselines3.common.vec_env import VecNormalize

__all__ = ["from_sb3"]

Algo = Literal["td3", "sac", "ddpg", "ppo", "a2c"]
_ALGOS: tuple[str, ...] = ("ddpg", "td3", "sac", "ppo", "a2c")  # DDPG first: it subclasses TD3
_REDUCE = ("min", "mean", "max")
_INSTALL = "pip install torchrl-multicalf[sb3]"


def _import_sb3() -> Any:
    try:
        import stable_baselines3
        from stable_baselines3.common.vec_env import VecNormalize  # noqa: F401
    except ImportError as err:
        raise ImportError(
            f"from_sb3 needs Stable-Baselines3, an optional dependency of torchrl-multicalf: {_INSTALL} "
            f"(or pip install 'stable-baselines3>=2.8'). The import failed with: {err}"
        ) from err
    return stable_baselines3


def _flat(tensor: torch.Tensor, dim: int) -> torch.Tensor:
    """``[*batch, dim]`` -> ``[N, dim]`` float32, as SB3's ``preprocess_obs`` casts a Box observation."""
    return tensor.reshape(-1, dim).to(torch.float32)


class _SB3Action(nn.Module):
    """SB3's action for ``model.predict(obs, deterministic=...)``, in the env's action space."""

    net: Any
    low: torch.Tensor
    high: torch.Tensor

    def __init__(self, policy: nn.Module, algo: str, low: torch.Tensor, high: torch.Tensor, squash: bool) -> None:
        super().__init__()
        # TD3/DDPG/SAC: the actor network alone (its output is tanh-squashed to [-1, 1]);
        # PPO/A2C: the whole ActorCriticPolicy (the distribution head needs it).
        self.net = policy.actor if algo in ("td3", "ddpg", "sac") else policy
        self.algo = algo
        self.squash = squash
        self.register_buffer("low", low)
        self.register_buffer("high", high)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        batch = observation.shape[:-1]
        obs = _flat(observation, observation.shape[-1])
        deterministic = exploration_type() != ExplorationType.RANDOM
        if self.algo in ("td3", "ddpg"):
            action = self.net(obs)  # SB3 adds TD3/DDPG's exploration noise outside the policy
        elif self.algo == "sac":
            action = self.net(obs, deterministic=deterministic)
        else:
            action = self.net.get_distribution(obs).get_actions(deterministic=deterministic)
        action = action.reshape(obs.shape[0], -1)
        if self.squash:  # BasePolicy.unscale_action: [-1, 1] -> [low, high]
            action = self.low + (0.5 * (action + 1.0) * (self.high - self.low))
        else:  # BasePolicy.predict clips an unsquashed Gaussian action to the Box
            action = torch.clamp(action, self.low, self.high)
        return action.reshape(*batch, action.shape[-1])


class _SB3QValue(nn.Module):
    """Critic ``index`` of an SB3 ``ContinuousCritic`` at an env-space action (rescaled to [-1, 1] first)."""

    critic: Any
    low: torch.Tensor
    high: torch.Tensor

    def __init__(self, critic: nn.Module, index: int, low: torch.Tensor, high: torch.Tensor) -> None:
        super().__init__()
        self.critic = critic
        self.index = index
        self.register_buffer("low", low)
        self.register_buffer("high", high)

    def forward(self, action: torch.Tensor, observation: torch.Tensor) -> torch.Tensor:
        batch = observation.shape[:-1]
        obs = _flat(observation, observation.shape[-1])
        act = _flat(action, action.shape[-1])
        # SB3's critics (and replay buffers) see actions scaled to [-1, 1]: BasePolicy.scale_action
        scaled = 2.0 * ((act - self.low) / (self.high - self.low)) - 1.0
        features = self.critic.extract_features(obs, self.critic.features_extractor)
        q = self.critic.q_networks[self.index](torch.cat([features, scaled], dim=1))
        return q.reshape(*batch, 1)


class _SB3StateValue(nn.Module):
    """``ActorCriticPolicy.predict_values``, shape ``[*batch, 1]``."""

    policy: Any

    def __init__(self, policy: nn.Module) -> None:
        super().__init__()
        self.policy = policy

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        batch = observation.shape[:-1]
        return self.policy.predict_values(_flat(observation, observation.shape[-1])).reshape(*batch, 1)


def _algo_of(model: Any, sb3: Any) -> str:
    classes = {"ddpg": sb3.DDPG, "td3": sb3.TD3, "sac": sb3.SAC, "ppo": sb3.PPO, "a2c": sb3.A2C}
    for name in _ALGOS:
        if isinstance(model, classes[name]):
            return name
    raise TypeError(
        "model must be a Stable-Baselines3 TD3, SAC, DDPG, PPO or A2C model, or the path of one's .zip "
        f"with algo=...; got {type(model).__module__}.{type(model).__name__}."
    )


def _box_shape(space: Any, what: str) -> tuple[int, ...]:
    from gymnasium import spaces  # SB3's spaces (SB3 needs Gymnasium)

    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(
            f"a Multi-CALF branch needs a flat (1-D) Box {what} space; the model's {what}_space is {space}."
        )
    return tuple(space.shape)


def _check_spec(spec: TensorSpec | None, name: str, shape: tuple[int, ...], key: NestedKey) -> TensorSpec | None:
    if spec is None:
        return None
    if isinstance(spec, Composite):
        if key not in spec.keys(True, True):
            raise ValueError(f"{name} has no entry {key!r}; its keys are {sorted(map(str, spec.keys(True, True)))}.")
        spec = spec[key]
    if not isinstance(spec, TensorSpec):
        raise TypeError(f"{name} must be a torchrl TensorSpec (or a Composite holding {key!r}); got {type(spec)}.")
    trailing = tuple(spec.shape[-len(shape) :]) if len(spec.shape) >= len(shape) else tuple(spec.shape)
    if trailing != shape:
        raise ValueError(
            f"the SB3 model was trained for {name.split('_')[0]}s of shape {shape}, but {name} has shape "
            f"{tuple(spec.shape)} (feature shape {trailing}): this model belongs to another env."
        )
    return spec


def _check_bounds(spec: TensorSpec | None, low: torch.Tensor, high: torch.Tensor) -> None:
    if not isinstance(spec, Bounded):
        return
    spec_low = spec.space.low.reshape(-1, low.shape[-1]).to(torch.float32).cpu()
    spec_high = spec.space.high.reshape(-1, high.shape[-1]).to(torch.float32).cpu()
    if not (torch.allclose(spec_low, low) and torch.allclose(spec_high, high)):
        raise ValueError(
            f"action_spec's bounds (low={spec_low[0].tolist()}, high={spec_high[0].tolist()}) differ from the SB3 "
            f"model's action space (low={low.tolist()}, high={high.tolist()}); SB3 rescales its actions to its "
            "own bounds, so they would be wrong in this env."
        )


def _normalizer(
    vec_normalize: Any, sb3: Any, obs_shape: tuple[int, ...], key: NestedKey
) -> ObservationNormalizer | None:
    if isinstance(vec_normalize, (str, os.PathLike)):
        with open(vec_normalize, "rb") as file:  # what VecNormalize.load does, without needing a VecEnv
            vec_normalize = pickle.load(file)
    if not isinstance(vec_normalize, sb3.common.vec_env.VecNormalize):
        raise TypeError(
            "vec_normalize must be a stable_baselines3 VecNormalize, or the path its .save() wrote; "
            f"got {type(vec_normalize).__name__}."
        )
    if not vec_normalize.norm_obs:
        return None
    rms = vec_normalize.obs_rms
    if isinstance(rms, dict):
        raise ValueError("vec_normalize holds statistics for a Dict observation space; from_sb3 needs a flat Box.")
    if tuple(rms.mean.shape) != obs_shape:
        raise ValueError(
            f"vec_normalize normalises observations of shape {tuple(rms.mean.shape)}, but the model reads "
            f"observations of shape {obs_shape}: these statistics belong to another env."
        )
    mean = torch.as_tensor(rms.mean, dtype=torch.float64)
    scale = torch.sqrt(torch.as_tensor(rms.var, dtype=torch.float64) + vec_normalize.epsilon)
    return ObservationNormalizer(mean, scale, clip=float(vec_normalize.clip_obs), in_key=key, out_key=NORMALIZED_KEY)


def _copy_policy(policy: Any) -> Any:
    """A fresh policy with the same weights, rebuilt as ``BasePolicy.save``/``load`` do (on the CPU).

    ``copy.deepcopy`` fails on a policy that has run: its distribution keeps non-leaf tensors.
    """
    clone = type(policy)(**policy._get_constructor_parameters())
    clone.load_state_dict(policy.state_dict())
    return clone.to("cpu")


def _bounds(model: Any) -> tuple[torch.Tensor, torch.Tensor]:
    space = model.action_space
    return torch.as_tensor(space.low, dtype=torch.float32), torch.as_tensor(space.high, dtype=torch.float32)


def _zero(_progress_remaining: float) -> float:
    return 0.0


def from_sb3(
    model: BaseAlgorithm | str | os.PathLike,
    *,
    algo: Algo | None = None,
    reduce: Literal["min", "mean", "max"] | None = None,
    vec_normalize: VecNormalize | str | os.PathLike | None = None,
    observation_spec: TensorSpec | None = None,
    action_spec: TensorSpec | None = None,
    observation_key: NestedKey = "observation",
    action_key: NestedKey = "action",
    device: torch.device | str | None = None,
) -> tuple[TensorDictModuleBase, TensorDictModuleBase]:
    r"""A Stable-Baselines3 model as ``(actor, value)``, ready for :class:`~torchrl_multicalf.MultiCALFModule`.

    The actor reads ``observation_key`` and writes ``action_key``: exactly what
    ``model.predict(obs, deterministic=True)`` returns, in the env's action space (TD3, DDPG and SAC
    squash to :math:`[-1, 1]` and are rescaled to the Box as SB3's ``unscale_action`` does; PPO and
    A2C's Gaussian mean is clipped to the Box as ``predict`` does). Under
    ``set_exploration_type(ExplorationType.RANDOM)`` (a collector's default) SAC, PPO and A2C
    sample from their distribution instead, as ``predict(obs, deterministic=False)``; TD3 and DDPG
    stay deterministic (SB3 adds their exploration noise outside the policy). With gSDE the branch
    draws its own exploration matrix, so its samples are not the model's.

    The value is the critic of that policy:

    * TD3 and SAC: :math:`V(s) = \mathrm{reduce}_i\, Q_i(s, a)` over the twin critics, a
      :class:`~torchrl_multicalf.TwinQValue` writing ``"state_action_value"`` (the env-space action
      is rescaled to :math:`[-1, 1]`, the space SB3's critics were trained in). Inside
      ``MultiCALFModule`` the branch's actor runs first, so this is :math:`Q(s, \pi(s))`.
    * DDPG: its first critic, same key.
    * PPO and A2C: ``policy.predict_values(s)``, written to ``"state_value"``.

    With ``vec_normalize``, SB3's ``VecNormalize`` observation statistics are frozen into an
    :class:`~torchrl_multicalf.agents.observation_normalizer.ObservationNormalizer` in front of both
    modules (``clip((obs - mean) / sqrt(var + epsilon), -clip_obs, clip_obs)``, as
    ``VecNormalize.normalize_obs``), so both read the raw observation, as
    :func:`~torchrl_multicalf.agents.load_ppo` does for its normaliser. Reward normalisation plays
    no part in a policy and is ignored.

    The modules hold a copy of the model's networks (moved to ``device``, in eval mode): training the
    model further does not change them, and the model is left as it was.

    Args:
        model (BaseAlgorithm or path-like): a ``TD3``, ``SAC``, ``DDPG``, ``PPO`` or ``A2C`` model
            (``MlpPolicy``; flat Box observation and action spaces), or the path of a ``.zip`` that
            ``model.save`` wrote, loaded with ``<Algo>.load(path, device="cpu")``.

    Keyword Args:
        algo (str, optional): ``"td3"``, ``"sac"``, ``"ddpg"``, ``"ppo"`` or ``"a2c"``. Required with a
            path; with a model, checked against its class. Defaults to ``None``.
        reduce (str, optional): how the twin critics of TD3/SAC are combined: ``"min"`` (the TD3
            convention), ``"mean"`` or ``"max"``. Only for TD3 and SAC. Defaults to ``None``
            (``"min"``).
        vec_normalize (VecNormalize or path-like, optional): the statistics the model was trained
            with, or the path ``VecNormalize.save`` wrote. Defaults to ``None`` (raw observations).
        observation_spec (TensorSpec, optional): the env's observation spec (or its ``Composite``,
            read at ``observation_key``); a model for another observation shape is refused.
            Defaults to ``None`` (not checked).
        action_spec (TensorSpec, optional): the env's action spec; another shape, or other bounds,
            is refused. Defaults to ``None`` (not checked).
        observation_key (NestedKey): the raw observation. Defaults to ``"observation"``.
        action_key (NestedKey): the action the actor writes and the Q-critic reads. Defaults to ``"action"``.
        device (torch.device, optional): where to put the modules. Defaults to ``None`` (CPU).

    .. warning::
        A ``.zip`` (and a ``VecNormalize`` file) is loaded the SB3 way, which unpickles parts of
        it: a crafted file can run arbitrary code when it is loaded. Load only files you trust.

    Needs the ``sb3`` extra: ``pip install torchrl-multicalf[sb3]``. The core package does not import
    Stable-Baselines3.

    Examples:
        >>> from stable_baselines3 import TD3
        >>> from tensordict import TensorDict
        >>> model = TD3("MlpPolicy", "Pendulum-v1", policy_kwargs={"net_arch": [8]}, seed=0, device="cpu")
        >>> actor, value = from_sb3(model)
        >>> obs = torch.tensor([[1.0, 0.0, 0.0], [-1.0, 0.0, 1.0]])
        >>> with torch.no_grad():
        ...     td = value(actor(TensorDict(observation=obs, batch_size=[2])))
        >>> expected, _ = model.predict(obs.numpy(), deterministic=True)
        >>> torch.equal(td["action"], torch.from_numpy(expected)), td["state_action_value"].shape
        (True, torch.Size([2, 1]))
    """
    sb3 = _import_sb3()
    if algo is not None and algo not in _ALGOS:
        raise ValueError(f"algo must be one of {tuple(sorted(_ALGOS))} or None; got {algo!r}.")
    if reduce is not None and reduce not in _REDUCE:
        raise ValueError(f"reduce must be one of {_REDUCE} or None; got {reduce!r}.")
    if not isinstance(model, (str, os.PathLike)):
        algorithm: Any = model
    else:
        if algo is None:
            raise ValueError(
                f"algo is needed to load {str(model)!r} (e.g. algo='td3'): the .zip is loaded with that class's load()."
            )
        classes = {"ddpg": sb3.DDPG, "td3": sb3.TD3, "sac": sb3.SAC, "ppo": sb3.PPO, "a2c": sb3.A2C}
        # the training schedules are not needed to act, and a schedule pickled by reference (a class of the script
        # that trained the model) may not be importable here: SB3 then replaces them instead of unpickling them
        unused = {"learning_rate": 0.0, "lr_schedule": _zero, "clip_range": _zero, "clip_range_vf": None}
        algorithm = classes[algo].load(model, device="cpu", custom_objects=unused)
    kind = _algo_of(algorithm, sb3)
    if algo is not None and algo != kind:
        raise ValueError(f"algo={algo!r} was given, but the model is a {type(algorithm).__name__} ({kind!r}).")
    if reduce is not None and kind not in ("td3", "sac"):
        what = "its first critic" if kind == "ddpg" else "policy.predict_values"
        raise ValueError(
            f"reduce combines the twin critics of TD3 and SAC; a {kind.upper()} model's value is {what}, "
            f"so leave reduce unset; got reduce={reduce!r}."
        )
    obs_shape = _box_shape(algorithm.observation_space, "observation")
    act_shape = _box_shape(algorithm.action_space, "action")
    _check_spec(observation_spec, "observation_spec", obs_shape, observation_key)
    _check_bounds(_check_spec(action_spec, "action_spec", act_shape, action_key), *_bounds(algorithm))
    norm = None if vec_normalize is None else _normalizer(vec_normalize, sb3, obs_shape, observation_key)
    obs_in = NORMALIZED_KEY if norm is not None else observation_key

    policy = _copy_policy(algorithm.policy)
    low, high = _bounds(algorithm)
    actor_core = TensorDictModule(
        _SB3Action(policy, kind, low, high, squash=bool(policy.squash_output)),
        in_keys=[obs_in],
        out_keys=[action_key],
    )
    value_core: TensorDictModuleBase
    if kind in ("td3", "sac", "ddpg"):
        n_critics = 1 if kind == "ddpg" else len(policy.critic.q_networks)
        critics = [
            TensorDictModule(
                _SB3QValue(policy.critic, i, low, high),
                in_keys=[action_key, obs_in],
                out_keys=["state_action_value"],
            )
            for i in range(n_critics)
        ]
        value_core = TwinQValue(critics, reduce=reduce or "min")
        value_key = "state_action_value"
    else:
        value_core = TensorDictModule(_SB3StateValue(policy), in_keys=[obs_in], out_keys=["state_value"])
        value_key = "state_value"
    actor: TensorDictModuleBase = actor_core
    value: TensorDictModuleBase = value_core
    if norm is not None:
        actor = TensorDictSequential(norm, actor_core)
        value = TensorDictSequential(copy.deepcopy(norm), value_core, selected_out_keys=[value_key])
    return actor.to(device).eval(), value.to(device).eval()
