"""Checkpoint files: atomic writes, safe (``weights_only``) reads, hash checks, clear errors.

A checkpoint is a plain dictionary of tensors and Python primitives saved with :func:`torch.save`
and read back with ``torch.load(..., weights_only=True)``: it is data, never code. The layout is::

    {
        "format": "torchrl-multicalf-checkpoint", "format_version": 1,
        "algo": "td3" | "ppo", "env_id": str, "frames": int,
        "obs_dim": int, "action_low": Tensor, "action_high": Tensor,
        "network": {"hidden_sizes": [...], "activation": str},
        "weights": {"actor": state_dict, "qvalue" | "value": state_dict},
        "obs_norm": {"loc": Tensor, "scale": Tensor, "clip": float} | None,
        "config": dict, "versions": dict,
        "train_state": dict,   # optimisers, RNG, counters: what ``checkpoint.resume`` needs
    }
"""

from __future__ import annotations

import hashlib
import os
import random
import re
from pathlib import Path
from typing import Any

import numpy as np
import torch

from torchrl_multicalf.atomic_write import atomic_write

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "CheckpointError",
    "checkpoint_payload",
    "library_versions",
    "read_checkpoint",
    "rng_state",
    "save_checkpoint",
    "set_rng_state",
    "sha256_of",
    "shipped_checkpoint",
    "snapshot_due",
    "verify_sha256",
    "write_snapshot",
]

FORMAT = "torchrl-multicalf-checkpoint"
FORMAT_VERSION = 1
_REQUIRED = (
    "algo",
    "env_id",
    "frames",
    "obs_dim",
    "action_low",
    "action_high",
    "network",
    "weights",
)


class CheckpointError(ValueError):
    """A checkpoint file is missing, corrupt, foreign or of the wrong kind."""


#: The repository's ``checkpoints/`` folder (beside the package in a clone installed with ``pip install -e .``).
SHIPPED_DIR = Path(__file__).resolve().parents[2] / "checkpoints"


#: An environment variable naming the shipped checkpoints' folder, for an install that is not a clone (a wheel).
SHIPPED_ENV = "TORCHRL_MULTICALF_CHECKPOINTS"


def shipped_dir() -> Path:
    """The shipped checkpoints' folder: ``$TORCHRL_MULTICALF_CHECKPOINTS`` when set, else the repository's
    ``checkpoints/`` beside the package (:data:`SHIPPED_DIR`, which a wheel install does not have).

    Examples:
        >>> shipped_dir() == SHIPPED_DIR or "TORCHRL_MULTICALF_CHECKPOINTS" in os.environ
        True
    """
    override = os.environ.get(SHIPPED_ENV)
    return Path(override) if override else SHIPPED_DIR


def shipped_checkpoint(name: str) -> Path:
    """The path of a checkpoint shipped in the repository's ``checkpoints/`` folder, from any working directory.

    Args:
        name (str): the file under ``checkpoints/``, e.g. ``"hopper-v5/td3.pt"``.

    Raises:
        CheckpointError: no such shipped file (the message lists the shipped ones), or no shipped folder (an
            install that is not a clone of the repository, without ``$TORCHRL_MULTICALF_CHECKPOINTS``).

    Examples:
        >>> path = shipped_checkpoint("hopper-v5/td3.pt")
        >>> path.is_absolute(), path.relative_to(path.parents[2]).as_posix()
        (True, 'checkpoints/hopper-v5/td3.pt')
        >>> shipped_checkpoint("hopper-v5/sac.pt")
        Traceback (most recent call last):
        ...
        torchrl_multicalf.agents.checkpoint.CheckpointError: no shipped checkpoint 'hopper-v5/sac.pt'; the shipped \
ones are ... hopper-v5/ppo.pt, hopper-v5/td3.pt, pendulum-v1/energy_value.pt, pendulum-v1/td3.pt (and the ladder, \
hopper-v5/ladder/*.pt).
    """
    folder = shipped_dir()
    if not folder.is_dir():
        raise CheckpointError(
            f"no shipped checkpoints: {str(folder)!r} does not exist. They live in the repository's checkpoints/ "
            f"folder: install the package from a clone (pip install -e .), or point {SHIPPED_ENV} at that folder."
        )
    path = folder / name
    if not path.is_file():
        shipped = sorted(p.relative_to(folder).as_posix() for p in folder.glob("*/*.pt"))
        raise CheckpointError(
            f"no shipped checkpoint {name!r}; the shipped ones are {', '.join(shipped)} (and the ladder, "
            "hopper-v5/ladder/*.pt)."
        )
    return path


def library_versions() -> dict[str, str]:
    """Versions of the libraries a checkpoint depends on (Gymnasium's when it is installed: the experiment kit's).

    Examples:
        >>> sorted(library_versions())
        ['gymnasium', 'tensordict', 'torch', 'torchrl', 'torchrl_multicalf']
    """
    import tensordict
    import torchrl

    import torchrl_multicalf

    versions = {
        "torch": str(torch.__version__),
        "torchrl": str(torchrl.__version__),
        "tensordict": str(tensordict.__version__),
        "torchrl_multicalf": str(torchrl_multicalf.__version__),
    }
    try:
        import gymnasium
    except ImportError:  # a core install (no experiment kit)
        return versions
    return {**versions, "gymnasium": str(gymnasium.__version__)}


def checkpoint_payload(
    *,
    algo: str,
    env_id: str,
    frames: int,
    obs_dim: int,
    action_low: torch.Tensor,
    action_high: torch.Tensor,
    network: dict[str, Any],
    weights: dict[str, Any],
    config: dict[str, Any],
    train_state: dict[str, Any],
    obs_norm: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """The checkpoint layout of the module docstring, filled in: the one place it is assembled.

    :class:`~torchrl_multicalf.training.loop.TrainingLoop` builds every checkpoint and snapshot of the
    training scripts with it; :func:`read_checkpoint` and the loaders read it.

    Keyword Args:
        algo (str): ``"td3"`` or ``"ppo"``.
        env_id (str): the env trained on.
        frames (int): frames trained.
        obs_dim (int): the observation size.
        action_low (Tensor): the action space's lower bound.
        action_high (Tensor): its upper bound.
        network (dict): ``hidden_sizes`` and ``activation``.
        weights (dict): ``actor`` and ``qvalue`` (TD3) or ``value`` (PPO) state dicts.
        config (dict): the run's config.
        train_state (dict): what resuming needs; empty for a weights-only file.
        obs_norm (dict, optional): frozen observation statistics (``loc``, ``scale``, ``clip``). Defaults to ``None``.

    Examples:
        >>> p = checkpoint_payload(algo="td3", env_id="Pendulum-v1", frames=400, obs_dim=3,
        ...     action_low=torch.tensor([-2.0]), action_high=torch.tensor([2.0]), network={}, weights={},
        ...     config={}, train_state={})
        >>> p["frames"], sorted(p["versions"])[:2], "train_state" in p
        (400, ['gymnasium', 'tensordict'], False)
    """
    payload = {
        "algo": algo,
        "env_id": env_id,
        "frames": int(frames),
        "obs_dim": int(obs_dim),
        "action_low": torch.as_tensor(action_low).clone(),
        "action_high": torch.as_tensor(action_high).clone(),
        "network": dict(network),
        "weights": weights,
        "obs_norm": obs_norm,
        "config": config,
        "versions": library_versions(),
    }
    if train_state:
        payload["train_state"] = train_state
    return payload


def save_checkpoint(path: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Writes ``payload`` atomically: a temp file in the same folder, fsync, then rename.

    A run killed during the write leaves the previous checkpoint intact.

    Args:
        path (path-like): destination file.
        payload (dict): the checkpoint content (see the module docstring).

    Examples:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp()
        >>> p = save_checkpoint(os.path.join(d, "x.pt"), {"algo": "td3"})
        >>> sorted(os.listdir(d))
        ['x.pt']
    """
    payload = {"format": FORMAT, "format_version": FORMAT_VERSION, **payload}
    return atomic_write(path, lambda f: torch.save(payload, f))


def snapshot_frames(path: str | os.PathLike) -> int:
    """The frame count in a snapshot's name, as :func:`write_snapshot` writes it (``{algo}_{frames:08d}.pt``).

    Examples:
        >>> snapshot_frames("snapshots/td3_00170000.pt"), snapshot_frames("ppo_00004096.pt")
        (170000, 4096)
    """
    match = re.fullmatch(r"(?:td3|ppo)_(\d+)", Path(path).stem)
    if match is None:
        raise ValueError(f"not a snapshot name ({{td3,ppo}}_<frames>.pt): {Path(path).name}")
    return int(match.group(1))


def write_snapshot(directory: str | os.PathLike, payload: dict[str, Any]) -> Path:
    """Writes the weights-only part of a checkpoint as ``{algo}_{frames:08d}.pt`` in ``directory``.

    A snapshot is a checkpoint without ``train_state`` (no optimiser, RNG or buffer): small,
    ``weights_only``-loadable, and read by :func:`~torchrl_multicalf.agents.load_td3` /
    :func:`~torchrl_multicalf.agents.load_ppo` like any checkpoint. Training writes one every
    ``checkpoint.snapshot_interval`` frames; a checkpoint ladder is a folder of them.

    Args:
        directory (path-like): the snapshot folder (created if missing).
        payload (dict): a full checkpoint payload; ``train_state`` is left out.

    Examples:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp()
        >>> p = write_snapshot(d, {"algo": "td3", "frames": 25_000, "train_state": {"rng": 1}})
        >>> p.name, "train_state" in torch.load(p, weights_only=True)
        ('td3_00025000.pt', False)
    """
    light = {k: v for k, v in payload.items() if k != "train_state"}
    return save_checkpoint(Path(directory) / f"{payload['algo']}_{int(payload['frames']):08d}.pt", light)


def snapshot_due(frames_before: int, frames_after: int, *, interval: int, start: int = 0) -> bool:
    """Whether a batch that took the frame counter from ``frames_before`` to ``frames_after``
    crossed a snapshot point (``start``, ``start + interval``, ...). ``interval <= 0`` disables snapshots.

    Examples:
        >>> snapshot_due(99_000, 100_352, interval=100_000)
        True
        >>> snapshot_due(100_352, 102_400, interval=100_000)
        False
        >>> snapshot_due(24_000, 25_000, interval=25_000, start=300_000)
        False
        >>> snapshot_due(299_000, 300_000, interval=25_000, start=300_000)
        True
    """
    if interval <= 0 or frames_after < start:
        return False
    last_point = start + ((frames_after - start) // interval) * interval
    return frames_before < last_point <= frames_after


def sha256_of(path: str | os.PathLike) -> str:
    """Hex SHA-256 of a file.

    Examples:
        >>> import tempfile
        >>> f = tempfile.NamedTemporaryFile(delete=False); _ = f.write(b"abc"); f.close()
        >>> sha256_of(f.name)[:16]
        'ba7816bf8f01cfea'
    """
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def verify_sha256(path: str | os.PathLike) -> bool:
    """Checks ``path`` against a ``SHA256SUMS`` file in its folder, if that file lists it.

    Returns ``True`` when a listed hash matched, ``False`` when no ``SHA256SUMS`` lists the file
    (a checkpoint you trained yourself), and raises :class:`CheckpointError` on a mismatch.

    Examples:
        >>> import tempfile, os
        >>> d = tempfile.mkdtemp(); p = os.path.join(d, "a.pt")
        >>> with open(p, "wb") as f: _ = f.write(b"abc")
        >>> verify_sha256(p)
        False
        >>> with open(os.path.join(d, "SHA256SUMS"), "w") as f: _ = f.write(sha256_of(p) + "  a.pt\\n")
        >>> verify_sha256(p)
        True
    """
    path = Path(path)
    sums = path.parent / "SHA256SUMS"
    if not sums.is_file():
        return False
    expected = None
    for line in sums.read_text().splitlines():
        parts = line.split()
        if len(parts) == 2 and parts[1].lstrip("*") == path.name:
            expected = parts[0]
    if expected is None:
        return False
    actual = sha256_of(path)
    if actual != expected:
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not match {str(sums)!r}: expected sha256 {expected}, "
            f"got {actual}. The file is corrupt or was replaced; restore it (git checkout) or "
            "update SHA256SUMS if you retrained it on purpose."
        )
    return True


def read_checkpoint(
    path: str | os.PathLike,
    *,
    algo: str | None = None,
    sha256: str | None = None,
    env_id: str | None = None,
    obs_dim: int | None = None,
    action_dim: int | None = None,
) -> dict[str, Any]:
    """Reads and validates a checkpoint (``weights_only=True``; hash-checked when listed).

    Args:
        path (path-like): the checkpoint file.

    Keyword Args:
        algo (str, optional): the expected ``"td3"`` or ``"ppo"``. Defaults to ``None`` (any).
        sha256 (str, optional): the file's expected SHA-256 (hex), for a file outside a folder with
            ``SHA256SUMS``. Defaults to ``None``.
        env_id (str, optional): the env the agent must have been trained on. Defaults to ``None``.
        obs_dim (int, optional): the observation size the agent must read. Defaults to ``None``.
        action_dim (int, optional): the action size it must write. Defaults to ``None``.

    Raises:
        CheckpointError: the file is missing, unreadable, not ours, of the wrong algorithm or
            lacks a required entry. The message names the file and what is wrong.

    Examples:
        >>> import tempfile, os
        >>> p = os.path.join(tempfile.mkdtemp(), "foreign.pt")
        >>> torch.save({"hello": 1}, p)
        >>> read_checkpoint(p)
        Traceback (most recent call last):
        ...
        torchrl_multicalf.agents.checkpoint.CheckpointError: ... is not a torchrl-multicalf checkpoint ...
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {str(path)!r} does not exist.")
    verify_sha256(path)
    if sha256 is not None and (actual := sha256_of(path)) != sha256.lower():
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not match the given sha256: expected {sha256.lower()}, got {actual}."
        )
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as err:
        raise CheckpointError(
            f"checkpoint {str(path)!r} could not be read with torch.load(weights_only=True): "
            f"{type(err).__name__}: {err}"
        ) from err
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        raise CheckpointError(f"{str(path)!r} is not a torchrl-multicalf checkpoint (no 'format': {FORMAT!r} entry).")
    if payload.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(
            f"checkpoint {str(path)!r} has format_version {payload.get('format_version')!r}; "
            f"this library reads version {FORMAT_VERSION}."
        )
    missing = [k for k in _REQUIRED if k not in payload]
    if missing:
        raise CheckpointError(f"checkpoint {str(path)!r} lacks required entries {missing}.")
    if algo is not None and payload["algo"] != algo:
        raise CheckpointError(f"checkpoint {str(path)!r} holds a {payload['algo']!r} agent; expected {algo!r}.")
    trained = {"env_id": payload["env_id"], "obs_dim": payload["obs_dim"], "action_dim": _action_dim(payload)}
    wanted = {"env_id": env_id, "obs_dim": obs_dim, "action_dim": action_dim}
    wrong = {k: v for k, v in wanted.items() if v is not None and trained[k] is not None and v != trained[k]}
    if wrong:
        raise CheckpointError(
            f"checkpoint {str(path)!r} does not fit this env: it was trained with "
            + ", ".join(f"{k}={trained[k]!r}" for k in trained if trained[k] is not None)
            + "; asked for "
            + ", ".join(f"{k}={v!r}" for k, v in wanted.items() if v is not None)
            + "."
        )
    return payload


def _action_dim(payload: dict[str, Any]) -> int | None:
    low = payload.get("action_low")
    return int(low.shape[-1]) if isinstance(low, torch.Tensor) and low.dim() else None


def rng_state() -> dict[str, Any]:
    """The torch, numpy and Python RNG states, ``weights_only``-safe (TorchRL's ``GlobalRNGState``).

    Examples:
        >>> s = rng_state(); a = torch.rand(1); set_rng_state(s); bool(torch.rand(1) == a)
        True
    """
    from torchrl.checkpoint import GlobalRNGState

    return GlobalRNGState().state_dict()


def set_rng_state(state: dict[str, Any]) -> None:
    """Restores what :func:`rng_state` returned (or the first round's own format, for older checkpoints)."""
    if "torch_cpu" in state:
        from torchrl.checkpoint import GlobalRNGState

        GlobalRNGState().load_state_dict(state)
        return
    torch.set_rng_state(state["torch"])
    n = state["numpy"]
    np.random.set_state(
        (
            "MT19937",
            n["keys"].numpy().astype(np.uint32),
            n["pos"],
            n["has_gauss"],
            n["cached_gaussian"],
        )
    )
    random.setstate((state["python_version"], tuple(state["python"]), None))
