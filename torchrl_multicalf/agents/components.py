"""A base or an alternative named by one string: a checkpoint of this package, an SB3 model zip, or a controller."""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

from tensordict.nn import TensorDictModuleBase

__all__ = ["Component", "load_component", "sb3_algo"]

CONTROLLER_PREFIX = "controller:"
SHIPPED_PREFIX = "shipped:"


@dataclass
class Component:
    """A policy with its critic, as :class:`~torchrl_multicalf.MultiCALFModule` takes it, and where it came from.

    Attributes:
        actor (TensorDictModuleBase): reads ``"observation"``, writes ``"action"``.
        value (TensorDictModuleBase or None): its critic; ``None`` for a controller whose value is still to be
            given or fitted.
        kind (str): ``"td3"``, ``"ppo"`` (this package's checkpoints), ``"sb3"`` or ``"controller"``.
        name (str): what the tables call it (``TD3``, ``SB3 PPO``, ``EnergySwingUpController``).
        file (Path or None): the file it was read from (a controller has none).
    """

    actor: TensorDictModuleBase
    value: TensorDictModuleBase | None
    kind: Literal["td3", "ppo", "sb3", "controller"]
    name: str
    file: Path | None


#: ``ALGO:model.zip`` names an SB3 model's class where its saved data do not tell it.
SB3_ALGOS = ("ppo", "a2c", "sac", "td3", "ddpg")


def sb3_algo(path: str | os.PathLike) -> str:
    """The algorithm of an SB3 model zip, read from its saved hyperparameters (PPO's ``clip_range``, SAC's
    ``target_entropy``, TD3's ``target_policy_noise`` (DDPG: a TD3 with no target noise and no delay), A2C's
    ``n_steps`` without a clip range).

    Examples:
        >>> sb3_algo("checkpoints/control_tasks/pendulum/ppo_high_60000_steps.zip")
        'ppo'
    """
    import json
    import zipfile

    with zipfile.ZipFile(path) as archive:
        data = json.loads(archive.read("data"))
    if "clip_range" in data:
        return "ppo"
    if "target_entropy" in data:
        return "sac"
    if "target_policy_noise" in data:
        ddpg = data.get("policy_delay") == 1 and data.get("target_policy_noise") == 0.0
        return "ddpg" if ddpg else "td3"
    if "n_steps" in data:
        return "a2c"
    raise ValueError(f"cannot tell which SB3 algorithm saved {path}; name it: 'ppo:{path}' ({', '.join(SB3_ALGOS)}).")


def resolve(spec: str, root: str | os.PathLike) -> Path:
    """The file a spec names: ``shipped:NAME`` (a file under the repository's ``checkpoints/``), an absolute path, or
    a path relative to ``root`` (the folder the user launched from).

    Examples:
        >>> resolve("shipped:hopper-v5/td3.pt", "/anywhere").name, resolve("my/td3.pt", "/runs").as_posix()
        ('td3.pt', '/runs/my/td3.pt')
    """
    from torchrl_multicalf.agents.checkpoint import shipped_checkpoint

    if spec.startswith(SHIPPED_PREFIX):
        return shipped_checkpoint(spec[len(SHIPPED_PREFIX) :])
    path = Path(spec).expanduser()
    return path if path.is_absolute() else Path(root) / path


def load_component(
    spec: str,
    *,
    root: str | os.PathLike = ".",
    value: str | None = None,
    env_id: str | None = None,
    reduce: Literal["min", "mean", "max"] = "min",
) -> Component:
    """Loads a base or an alternative from one string, whatever it is.

    * ``path/to/run/td3.pt`` or ``ppo.pt``: a checkpoint of ``scripts/train_td3.py`` / ``train_ppo.py``
      (:func:`~torchrl_multicalf.agents.load_agent`, checked against ``env_id``);
    * ``path/to/model.zip``: a Stable-Baselines3 model (:func:`~torchrl_multicalf.agents.from_sb3`, its own critic;
      the algorithm read from the zip, :func:`sb3_algo`, or named: ``td3:path/to/model.zip``);
    * ``controller:NAME``: a controller of :data:`~torchrl_multicalf.controllers.CONTROLLERS` (or its class name);
      its critic is ``value`` (a file of ``scripts/fit_value.py``, :func:`~torchrl_multicalf.agents.load_value`),
      or ``None`` to fit on the spot (:func:`~torchrl_multicalf.agents.value_fit.fit_value`, the caller's step);
    * ``shipped:NAME``: a file under the repository's ``checkpoints/`` (e.g. ``shipped:hopper-v5/td3.pt``).

    Relative paths resolve against ``root``: the folder the user launched from.

    Args:
        spec (str): the component, as above.

    Keyword Args:
        root (path-like): where relative paths start. Defaults to ``"."``.
        value (str, optional): a controller's value file (same path rules); ignored for the others, whose
            checkpoints hold their critics. Defaults to ``None``.
        env_id (str, optional): checked against this package's checkpoints. Defaults to ``None``.
        reduce (str): TD3's twin-critic reduction. Defaults to ``"min"``.

    Raises:
        CheckpointError: a file that is not a checkpoint, SB3 zip or value file (the message says which it expected).

    Examples:
        >>> c = load_component("controller:energy_swing_up", value="shipped:pendulum-v1/energy_value.pt")
        >>> c.kind, c.name, type(c.value).__name__
        ('controller', 'EnergySwingUpController', 'ValueOperator')
        >>> load_component("shipped:hopper-v5/td3.pt", env_id="Hopper-v5").name
        'TD3'
    """
    from torchrl_multicalf.agents.checkpoint import CheckpointError
    from torchrl_multicalf.agents.loaders import agent_algo, load_agent, load_value

    if not isinstance(spec, str) or not spec:
        raise TypeError(f"a component is a path, an SB3 zip or 'controller:NAME'; got {spec!r}.")
    if spec.startswith(CONTROLLER_PREFIX):
        from torchrl_multicalf.controllers import make_controller

        actor = make_controller(spec[len(CONTROLLER_PREFIX) :])
        critic = None if value is None else load_value(resolve(value, root))
        return Component(actor, critic, "controller", type(actor).__name__, None)
    algo_prefix = spec.split(":", 1)[0] if ":" in spec else None
    if algo_prefix in SB3_ALGOS:
        spec = spec.split(":", 1)[1]
    path = resolve(spec, root)
    if not path.is_file():
        raise CheckpointError(f"component {spec!r}: {path} does not exist (relative paths start at {Path(root)}).")
    if path.suffix == ".zip":
        import zipfile

        if not zipfile.is_zipfile(path):
            raise CheckpointError(f"component {spec!r}: {path} is not a zip file, so not a Stable-Baselines3 model.")
        from torchrl_multicalf.agents.sb3 import from_sb3

        algo = algo_prefix if algo_prefix in SB3_ALGOS else sb3_algo(path)
        twin = algo in ("td3", "sac")
        actor, critic = from_sb3(path, algo=algo, **({"reduce": reduce} if twin else {}))  # type: ignore[arg-type]
        return Component(actor, critic, "sb3", f"SB3 {algo.upper()}", path)
    try:
        algo = agent_algo(path)
    except CheckpointError as err:
        raise CheckpointError(
            f"component {spec!r}: {path} is not a checkpoint of this package (a TD3/PPO .pt), an SB3 model (.zip) or "
            f"'controller:NAME' ({err})"
        ) from None
    if algo == "value":
        raise CheckpointError(
            f"component {spec!r}: {path} holds a fitted value, not a policy; give it as the controller's value "
            "(agents.alt_value) and the controller as 'controller:NAME'."
        )
    actor, critic = load_agent(path, reduce=reduce, **({} if env_id is None else {"env_id": env_id}))
    return Component(actor, critic, algo, algo.upper(), path)  # type: ignore[arg-type]
