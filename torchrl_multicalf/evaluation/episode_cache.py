"""A single policy's episodes, cached on disk and reused by later jobs (``scripts/evaluate.py``'s ``cache.dir``).

A policy alone gives the same episodes whatever it is later combined with, so a sweep over pairs runs each
checkpoint once: the file is keyed by the checkpoint's SHA-256 and every env setting (:func:`cache_file`), and
written atomically (:func:`cached_episodes`), so concurrent jobs may share the folder.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
from collections.abc import Callable
from pathlib import Path

from torchrl_multicalf.agents.checkpoint import library_versions, sha256_of
from torchrl_multicalf.atomic_write import atomic_write

__all__ = ["cache_file", "cached_episodes"]

_log = logging.getLogger(__name__)


def cache_file(
    folder: str | os.PathLike,
    checkpoint: str | os.PathLike,
    *,
    env: str,
    seed: int,
    num_envs: int,
    max_episode_steps: int,
    batch_mode: str,
    versions: dict[str, str] | None = None,
) -> Path:
    """Where ``checkpoint``'s episodes alone are cached: keyed by its SHA-256, every env setting and the libraries.

    The batch mode is in the key (``vector`` and ``serial`` give the same episodes bit for bit here, but a
    ``parallel`` env's workers need not), and so are the library versions, MuJoCo's included: another MuJoCo
    release moves deterministic Hopper returns by a few points.

    Args:
        folder (path-like): the cache folder.
        checkpoint (path-like): the policy's checkpoint file (its content, not its name, makes the key).

    Keyword Args:
        env (str): the env id.
        seed (int): the env seed.
        num_envs (int): the number of episodes (one per sub-env).
        max_episode_steps (int): the rollout's length.
        batch_mode (str): the batched env's mode (``vector``, ``serial``, ``parallel``).
        versions (dict, optional): the library versions in the key. Defaults to ``None``:
            :func:`~torchrl_multicalf.agents.checkpoint.library_versions` with MuJoCo's.

    Examples:
        >>> import tempfile
        >>> folder = Path(tempfile.mkdtemp())
        >>> _ = (folder / "a.pt").write_bytes(b"weights")
        >>> _ = (folder / "copy.pt").write_bytes(b"weights")
        >>> settings = {"env": "Hopper-v5", "seed": 0, "num_envs": 30, "max_episode_steps": 1000}
        >>> settings["batch_mode"] = "vector"
        >>> path = cache_file(folder / "cache", folder / "a.pt", **settings)
        >>> path.parent == folder / "cache", len(path.stem), path.suffix
        (True, 24, '.json')
        >>> path == cache_file(folder / "cache", folder / "copy.pt", **settings)  # same content, same file
        True
        >>> path == cache_file(folder / "cache", folder / "a.pt", **{**settings, "seed": 1})
        False
        >>> path == cache_file(folder / "cache", folder / "a.pt", **{**settings, "batch_mode": "parallel"})
        False
        >>> path == cache_file(folder / "cache", folder / "a.pt", **settings, versions={"mujoco": "0.0"})
        False
    """
    key = json.dumps(
        {
            "sha256": sha256_of(checkpoint),
            "env": env,
            "seed": seed,
            "num_envs": num_envs,
            "max_episode_steps": max_episode_steps,
            "batch_mode": batch_mode,
            "versions": _versions() if versions is None else versions,
        },
        sort_keys=True,
    )
    return Path(folder) / f"{hashlib.sha256(key.encode()).hexdigest()[:24]}.json"


def _versions() -> dict[str, str]:
    versions = library_versions()
    try:
        import mujoco
    except ImportError:
        return versions
    return {**versions, "mujoco": str(mujoco.__version__)}


def cached_episodes(
    path: str | os.PathLike,
    checkpoint: str | os.PathLike,
    run: Callable[[], dict[str, list]],
    *,
    log: logging.Logger | None = None,
) -> dict[str, list]:
    """The episodes cached at ``path``, else ``run()``'s, written there (atomically) for the next job.

    A cache written before the ``finished`` flag was kept is run again.

    Args:
        path (path-like): the cache file (:func:`cache_file`).
        checkpoint (path-like): the policy's checkpoint (named in the file and in the log).
        run (callable): runs the policy; returns its per-episode lists.
        log (Logger, optional): where a cache hit is logged (at INFO), keyword only. Defaults to this module's
            logger.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "cache" / "x.json"
        >>> episodes = {"returns": [1.0], "lengths": [3], "falls": [False], "finished": [True]}
        >>> cached_episodes(path, "a.pt", lambda: episodes) == episodes
        True
        >>> cached_episodes(path, "a.pt", lambda: {"returns": []})  # read back, not run
        {'returns': [1.0], 'lengths': [3], 'falls': [False], 'finished': [True]}
    """
    path = Path(path)
    if path.is_file():
        cached = json.loads(path.read_text())["episodes"]
        if "finished" in cached:  # a cache written before the flag was kept is run again
            (log or _log).info("single-policy episodes of %s read from %s", checkpoint, path)
            return cached
    episodes = run()
    # concurrent jobs may both write: same content, last rename wins
    atomic_write(path, json.dumps({"checkpoint": str(checkpoint), "episodes": episodes}))
    return episodes
