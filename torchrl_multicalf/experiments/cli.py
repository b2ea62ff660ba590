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
import sys
from collections.abc import Callable, Iterator
from typing import Any, TypeVar

__all__ = ["ConfigError", "config_key", "report_errors"]

log = logging.getLogger("torchrl_multicalf")
F = TypeVar("F", bound=Callable[..., Any])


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
        torchrl_multicalf.experiments.cli.ConfigError: agents.base_reduce must be one of (...); got 'median'.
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


def report_errors(what: str) -> Callable[[F], F]:
    """Decorates a Hydra ``main``: an exception becomes one logged line and exit status 1.

    The line reads ``{what} failed (overrides: ...): {type}: {message}``. With ``HYDRA_FULL_ERROR=1`` in the
    environment the exception is re-raised after the line (Hydra prints the traceback); in a multirun it is
    re-raised too, so Hydra records the job as failed and goes on with the others.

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

    def decorate(main: F) -> F:
        @functools.wraps(main)
        def wrapper(*args: Any, **kwargs: Any) -> Any:
            try:
                return main(*args, **kwargs)
            except Exception as err:
                message = " ".join(str(err).split())  # one line, whatever the library wrote
                log.error("%s failed (overrides: %s): %s: %s", what, _overrides(), type(err).__name__, message)
                if os.environ.get("HYDRA_FULL_ERROR") == "1" or _multirun():
                    raise
                sys.exit(1)

        return wrapper  # type: ignore[return-value]

    return decorate
