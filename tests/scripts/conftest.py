"""Running the scripts from tests: in the test's own process (the default) or in a fresh Python.

A fresh Python costs about 6 s of imports on this 2-core machine before a script does any work, and the script
tests run about sixty scripts. :func:`run_script` therefore runs a script's ``__main__`` in the test process, as
``python scripts/NAME.py OVERRIDES`` would (argv, working directory, ``sys.path[0]``, the environment the fresh
process gets), captures what it writes to stdout and stderr, turns ``SystemExit`` and an uncaught exception into
the exit status and traceback a fresh Python would give, and puts back what a script changes in its process:
working directory, argv, ``sys.path``, environment, signal handlers, torch's thread count, the global random
generators, warning filters and the logging handlers Hydra configured. ``fresh_process=True`` runs it in a new
Python instead; the tests that need one say so: compiled runs (Dynamo's caches and counters are per process),
checks that the output holds no warning line (pytest records warnings in its own process) and signals.
"""

from __future__ import annotations

import contextlib
import io
import logging
import os
import random
import runpy
import shutil
import signal
import subprocess
import sys
import traceback
import warnings
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra.core.global_hydra import GlobalHydra

ROOT = Path(__file__).resolve().parents[2]
#: what every script run sees in its environment, in either mode
SCRIPT_ENV = {"RL_WARNINGS": "0", "HYDRA_FULL_ERROR": "1"}


def _is_module(name: str) -> bool:
    """A study's runner (``studies.NAME.RUNNER``, run as ``python -m``) rather than a file under ``scripts/``."""
    return name.startswith("studies.")


def _fresh(name: str, overrides: tuple[str, ...], timeout: int) -> subprocess.CompletedProcess:
    command = ["-m", name] if _is_module(name) else [str(ROOT / "scripts" / name)]
    return subprocess.run(
        [sys.executable, *command, *overrides],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env={**os.environ, **SCRIPT_ENV},
    )


@contextlib.contextmanager
def _process_state_restored() -> Iterator[None]:
    """Puts back, on exit, the process-wide state a script run may change."""
    saved_argv, saved_path, saved_cwd, saved_env = sys.argv, list(sys.path), os.getcwd(), dict(os.environ)
    saved_signals = {sig: signal.getsignal(sig) for sig in (signal.SIGINT, signal.SIGTERM)}
    saved_threads = torch.get_num_threads()
    saved_rng = torch.get_rng_state(), np.random.get_state(), random.getstate()
    root = logging.getLogger()
    saved_root = root.level, list(root.handlers)
    loggers = {name: lg for name, lg in logging.Logger.manager.loggerDict.items() if isinstance(lg, logging.Logger)}
    saved_loggers = {name: (lg.level, list(lg.handlers), lg.propagate, lg.disabled) for name, lg in loggers.items()}
    try:
        with warnings.catch_warnings():
            yield
    finally:
        GlobalHydra.instance().clear()
        for lg in [root, *logging.Logger.manager.loggerDict.values()]:
            if not isinstance(lg, logging.Logger):
                continue
            before = saved_root[1] if lg is root else saved_loggers.get(lg.name, (0, [], True, False))[1]
            for handler in lg.handlers:
                if handler not in before:
                    handler.close()
        root.setLevel(saved_root[0])
        root.handlers[:] = saved_root[1]
        for name, lg in logging.Logger.manager.loggerDict.items():
            if isinstance(lg, logging.Logger):
                level, handlers, propagate, disabled = saved_loggers.get(name, (logging.NOTSET, [], True, False))
                lg.setLevel(level)
                lg.handlers[:] = handlers
                lg.propagate, lg.disabled = propagate, disabled
        torch.set_rng_state(saved_rng[0])
        np.random.set_state(saved_rng[1])
        random.setstate(saved_rng[2])
        torch.set_num_threads(saved_threads)
        for sig, handler in saved_signals.items():
            signal.signal(sig, handler)
        os.environ.clear()
        os.environ.update(saved_env)
        os.chdir(saved_cwd)
        sys.argv, sys.path[:] = saved_argv, saved_path


def _in_process(name: str, overrides: tuple[str, ...]) -> subprocess.CompletedProcess:
    script = ROOT.joinpath(*name.split(".")).with_suffix(".py") if _is_module(name) else ROOT / "scripts" / name
    argv = [str(script), *overrides]
    out, err = io.StringIO(), io.StringIO()
    code: int | str | None = 0
    frames = dict(torch._dynamo.utils.counters["frames"])
    with _process_state_restored(), contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        os.environ.update(SCRIPT_ENV)
        os.chdir(ROOT)
        sys.argv = argv
        # `python scripts/NAME.py` puts the script's folder first, `python -m studies.NAME.RUNNER` the launch folder
        sys.path.insert(0, str(ROOT if _is_module(name) else script.parent))
        try:
            if _is_module(name):
                sys.modules.pop(name, None)  # imported by a doctest: run it afresh, as `python -m` would
                runpy.run_module(name, run_name="__main__", alter_sys=True)
            else:
                runpy.run_path(str(script), run_name="__main__")
        except SystemExit as exit_:
            code = exit_.code
        except Exception:  # what the interpreter does with an uncaught exception
            traceback.print_exc()
            code = 1
        finally:
            for handler in logging.getLogger().handlers:
                handler.flush()
    if dict(torch._dynamo.utils.counters["frames"]) != frames:
        raise AssertionError(
            f"{name} {' '.join(overrides)} compiled in the test process (Dynamo's caches and counters would carry "
            "into later tests): run it with fresh_process=True"
        )
    if code is None:
        code = 0
    elif not isinstance(code, int):  # sys.exit("message") prints the message and exits 1
        err.write(f"{code}\n")
        code = 1
    return subprocess.CompletedProcess(argv, code, out.getvalue(), err.getvalue())


def run_in_test_process(name: str, *args: str) -> subprocess.CompletedProcess:
    """``python scripts/NAME ARGS`` run in the test's process, whatever its exit status."""
    return _in_process(name, args)


def _run(name: str, overrides: tuple[str, ...], timeout: int, fresh_process: bool) -> subprocess.CompletedProcess:
    return _fresh(name, overrides, timeout) if fresh_process else _in_process(name, overrides)


def run_script(
    name: str, *overrides: str, timeout: int = 600, fresh_process: bool = False
) -> subprocess.CompletedProcess:
    """Run ``scripts/NAME`` (or the study runner ``studies.NAME.RUNNER``, as ``python -m``) with ``overrides``; an
    ``AssertionError`` with its output if it fails.

    ``timeout`` applies to a fresh process only."""
    proc = _run(name, overrides, timeout, fresh_process)
    if proc.returncode != 0:
        raise AssertionError(f"{name} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}")
    return proc


def script_error(name: str, *overrides: str, timeout: int = 600, fresh_process: bool = False) -> str:
    """The stderr of a script run that must fail (an ``AssertionError`` if it exits 0)."""
    proc = _run(name, overrides, timeout, fresh_process)
    if proc.returncode == 0:
        raise AssertionError(f"{name} {' '.join(overrides)} exited 0; expected it to refuse.")
    return proc.stderr


def train_and_resume(
    script: str, *overrides: str, root: Path, frames: int, then: int, first: tuple = (), fresh_process: bool = False
) -> Path:
    """Train ``script`` to ``frames`` in ``root/a``, copy that run to ``root/b`` and resume the copy to ``then`` frames
    (a resumed run continues in its checkpoint's folder, so run a stays as it was); ``first``: run a's own overrides.
    Run a's console output is kept in ``root/a.stdout`` and ``root/a.stderr``."""
    checkpoint = script.removeprefix("train_").removesuffix(".py") + ".pt"
    proc = run_script(
        script,
        *overrides,
        *first,
        f"collector.total_frames={frames}",
        f"hydra.run.dir={root}/a",
        fresh_process=fresh_process,
    )
    (root / "a.stdout").write_text(proc.stdout)
    (root / "a.stderr").write_text(proc.stderr)
    shutil.copytree(root / "a", root / "b")
    run_script(
        script,
        *overrides,
        f"collector.total_frames={then}",
        f"checkpoint.resume={root}/b/{checkpoint}",
        f"hydra.run.dir={root}/b",
        fresh_process=fresh_process,
    )
    return root


@pytest.fixture(scope="session")
def script_runner():
    return run_script
