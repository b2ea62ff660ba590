"""One error behaviour for the Hydra scripts: a one-line error that names the config key, the traceback on request.

Every script under ``scripts/`` that runs as a Hydra app wraps its ``main`` in :func:`report_errors`: an error
is logged as one line (on the console and in the job's ``<script>.log``) and the script exits with status 1;
with ``HYDRA_FULL_ERROR=1`` the exception propagates and Hydra prints the whole traceback. Inside a multirun
the job's error is logged and re-raised, so that Hydra records the failed job and runs the others.
:func:`config_key` makes an error about a Python argument (``reduce``) name the Hydra key the user typed
(``agents.base_reduce``).
"""

from __future__ import annotations

import contextlib
import functools
import logging
import os
import shutil
import sys
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["ConfigError", "ResumedConfig", "config_key", "continue_in", "report_errors"]

log = logging.getLogger("torchrl_multicalf")


class ConfigError(ValueError):
    """A config value the library refused; the message names the Hydra key."""


@contextlib.contextmanager
def config_key(key: str, argument: str) -> Iterator[None]:
    """Inside the block, a ``ValueError``/``TypeError`` about the Python argument ``argument`` names ``key``.

    The library's messages start with the argument's name (``reduce must be one of ...``); a script that
    passes a config value to that argument reports it under the key the user set.

    Args:
        key (str): the Hydra key, e.g. ``"agents.base_reduce"``.
        argument (str): the Python argument it is passed to, e.g. ``"reduce"``.

    Examples:
        >>> from torchrl_multicalf import TwinQValue
        >>> with config_key("agents.base_reduce", "reduce"):
        ...     TwinQValue([], reduce="median")
        Traceback (most recent call last):
        ...
        torchrl_multicalf.cli.ConfigError: agents.base_reduce must be one of (...); got 'median'.
    """
    try:
        yield
    except (ValueError, TypeError) as err:
        text = str(err)
        if not text.startswith(f"{argument} "):
            raise
        raise ConfigError(f"{key}{text[len(argument) :]}") from err


def _multirun() -> bool:
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    return HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN


def _overrides() -> str:
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return "(none)"
    return " ".join(HydraConfig.get().overrides.task) or "(none)"


def _hydra_folder() -> tuple[Path, str] | None:
    from hydra.core.hydra_config import HydraConfig

    if not HydraConfig.initialized():
        return None
    cfg = HydraConfig.get()
    return Path(cfg.runtime.output_dir).resolve(), str(cfg.job.name)


def _job_log_handlers(folder: Path) -> list[logging.FileHandler]:
    return [
        h
        for h in logging.getLogger().handlers
        if isinstance(h, logging.FileHandler) and Path(h.baseFilename).resolve().parent == folder
    ]


def _holds_only_hydras_files(folder: Path, job: str) -> bool:
    return folder.is_dir() and {p.name for p in folder.iterdir()} <= {".hydra", f"{job}.log"}


def _remove_launch_folder(folder: Path, job: str) -> None:
    """Removes a run folder Hydra created in which the script wrote nothing (only ``.hydra`` and the job log)."""
    if _holds_only_hydras_files(folder, job):
        for handler in _job_log_handlers(folder):
            handler.close()
        shutil.rmtree(folder, ignore_errors=True)


def continue_in(run_dir: str | os.PathLike) -> Path:
    """A resumed run continues in its checkpoint's folder: the job log and Hydra's record move there.

    Hydra creates a new run folder for every launch, before the script knows it resumes. This appends the
    job's log (what the console shows) to ``run_dir/<job>.log``, keeps this launch's ``.hydra`` record as
    ``run_dir/.hydra/resumed_<launch folder name>``, and removes the launch folder (nothing else is written
    there). Without Hydra, or when the launch folder is ``run_dir``, it does nothing.

    Args:
        run_dir (path-like): the checkpoint's run folder.

    Returns:
        ``run_dir``.

    Examples:
        >>> continue_in("outputs/td3/2026-12-17_10-00-00")  # outside a Hydra app: nothing to move
        PosixPath('outputs/td3/2026-12-17_10-00-00')
    """
    run_dir = Path(run_dir)
    launch = _hydra_folder()
    if launch is None or launch[0] == run_dir.resolve():
        return run_dir
    folder, job = launch
    target = run_dir / f"{job}.log"
    for handler in _job_log_handlers(folder):
        handler.acquire()
        try:
            handler.flush()
            handler.close()
            written = Path(handler.baseFilename)
            with open(target, "a") as log_file:
                log_file.write(written.read_text() if written.is_file() else "")
            written.unlink(missing_ok=True)
            handler.baseFilename = os.path.abspath(target)
            handler.mode = "a"
            handler.stream = handler._open()
        finally:
            handler.release()
    record = folder / ".hydra"
    if record.is_dir():
        shutil.move(str(record), str(run_dir / ".hydra" / f"resumed_{folder.name}"))
    if folder.is_dir() and not any(folder.iterdir()):
        folder.rmdir()
    return run_dir


def _flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping) and value:
            flat.update(_flatten(value, f"{name}."))
        else:
            flat[name] = value
    return flat


#: Keys a resume never takes from the checkpoint: where to resume from.
_NOT_RESTORED = ("checkpoint.resume",)


@dataclass
class ResumedConfig:
    """A resumed run's settings: the checkpoint's own, with only the keys the command line gave changed.

    A training checkpoint stores its run's resolved config. Resuming with ``checkpoint.resume=PATH`` and a
    few overrides must continue *that* run: every key takes the checkpoint's value, then the command line's
    overrides are applied again; keys the checkpoint does not know (added to the defaults after it was
    written) keep the defaults. Overrides of ``network.*`` are refused (a resumed run keeps its networks,
    whose weights the checkpoint holds), naming the key.

    Attributes:
        cfg (DictConfig): the config to run with.
        changed (list of str): ``"key: checkpoint value -> new value"`` for every key the command line changed.
        added (list of str): keys the checkpoint lacked, with the default they take.

    Examples:
        >>> from omegaconf import OmegaConf
        >>> defaults = OmegaConf.create({"collector": {"total_frames": 1000, "init_random_frames": 25000},
        ...                              "checkpoint": {"resume": None}, "logger": {"new_key": 1}})
        >>> saved = {"collector": {"total_frames": 3000, "init_random_frames": 1000}, "checkpoint": {"resume": None}}
        >>> r = ResumedConfig.build(defaults, saved, ["checkpoint.resume=run/td3.pt", "collector.total_frames=5000"])
        >>> r.cfg.collector.init_random_frames, r.cfg.collector.total_frames, r.cfg.checkpoint.resume
        (1000, 5000, 'run/td3.pt')
        >>> r.changed, r.added
        (['collector.total_frames: 3000 -> 5000'], ['logger.new_key = 1'])
    """

    cfg: Any
    changed: list[str] = field(default_factory=list)
    added: list[str] = field(default_factory=list)

    @classmethod
    def build(cls, cfg: Any, saved: Mapping[str, Any], overrides: Sequence[str]) -> ResumedConfig:
        """``cfg`` (this launch's composed config) with the checkpoint's ``saved`` values, then ``overrides`` (the
        command line's ``key=value`` strings, e.g. ``HydraConfig.get().overrides.task``) applied again."""
        from hydra.core.override_parser.overrides_parser import OverridesParser
        from omegaconf import OmegaConf, open_dict

        new = OmegaConf.create(OmegaConf.to_container(cfg, resolve=False))
        current = _flatten(OmegaConf.to_container(cfg, resolve=True))  # type: ignore[arg-type]
        old = _flatten(saved)
        with open_dict(new):
            for key, value in old.items():
                if key in current and key not in _NOT_RESTORED:
                    OmegaConf.update(new, key, value, merge=False)
            given = OverridesParser.create().parse_overrides(list(overrides))
            for override in given:
                key = override.key_or_group
                if key.startswith("hydra.") or key.startswith("hydra/"):
                    continue
                if key.startswith("network.") and key in old and override.value() != old[key]:
                    raise ConfigError(
                        f"{key}={override.value()!r} differs from the resumed checkpoint's {old[key]!r}: a resumed "
                        "run keeps its networks (the checkpoint holds their weights); drop the override, or start a "
                        "new run."
                    )
                if override.is_delete():
                    continue
                OmegaConf.update(new, key, override.value(), merge=False)
        final = _flatten(OmegaConf.to_container(new, resolve=True))  # type: ignore[arg-type]
        changed = [
            f"{key}: {old[key]!r} -> {final[key]!r}"
            for key in final
            if key in old and key not in _NOT_RESTORED and old[key] != final[key]
        ]
        added = [f"{key} = {final[key]!r}" for key in final if key not in old]
        return cls(new, changed, added)

    def describe(self, path: str | os.PathLike) -> str:
        """One log line: what the resumed run takes from ``path`` and what the command line changed."""
        changed = "; ".join(self.changed) if self.changed else "none"
        line = f"resuming {path} with the run's own settings; changed on the command line: {changed}"
        if self.added:
            line += f"; not in the checkpoint (defaults): {'; '.join(self.added)}"
        return line


def report_errors(what: str) -> Callable[[Callable[..., Any]], Callable[..., Any]]:
    """Decorates a Hydra ``main``: an exception becomes one logged line and exit status 1.

    The line reads ``{what} failed (overrides: ...): {type}: {message}``. With ``HYDRA_FULL_ERROR=1`` in the
    environment the exception is re-raised after the line (Hydra prints the traceback); in a multirun it is
    re-raised too, so Hydra records the job as failed and goes on with the others. A run folder in which the
    failed run wrote nothing (only Hydra's ``.hydra`` and the job log) is removed; the line was on the console.

    Args:
        what (str): what the script does, for the message (``"training"``, ``"evaluation"``).

    Examples:
        >>> @report_errors("training")
        ... def main(cfg):
        ...     raise ValueError("collector.workers must be a positive int; got 0.")
        >>> main({})
        Traceback (most recent call last):
        ...
        SystemExit: 1
    """

    def decorate(main: Callable[..., Any]) -> Callable[..., Any]:
        @functools.wraps(main)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            try:
                return main(*args, **kwargs)
            except Exception as err:
                message = " ".join(str(err).split())  # one line, whatever the library wrote
                log.error("%s failed (overrides: %s): %s: %s", what, _overrides(), type(err).__name__, message)
                if _multirun():
                    raise
                if (launch := _hydra_folder()) is not None:
                    _remove_launch_folder(*launch)
                if os.environ.get("HYDRA_FULL_ERROR") == "1":
                    raise
                sys.exit(1)

        return wrapper

    return decorate
