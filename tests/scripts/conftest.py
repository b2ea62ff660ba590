from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(name: str, overrides: tuple[str, ...], timeout: int) -> subprocess.CompletedProcess:
    env = {**os.environ, "RL_WARNINGS": "0", "HYDRA_FULL_ERROR": "1"}
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / name), *overrides],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
        env=env,
    )


def run_script(name: str, *overrides: str, timeout: int = 600) -> subprocess.CompletedProcess:
    proc = _run(name, overrides, timeout)
    if proc.returncode != 0:
        raise AssertionError(f"{name} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}")
    return proc


def script_error(name: str, *overrides: str, timeout: int = 600) -> str:
    """The stderr of a script run that must fail (an ``AssertionError`` if it exits 0)."""
    proc = _run(name, overrides, timeout)
    if proc.returncode == 0:
        raise AssertionError(f"{name} {' '.join(overrides)} exited 0; expected it to refuse.")
    return proc.stderr


def train_and_resume(script: str, *overrides: str, root: Path, frames: int, then: int, first: tuple = ()) -> Path:
    """Train ``script`` to ``frames`` in ``root/a``, copy that run to ``root/b`` and resume the copy to ``then`` frames
    (a resumed run continues in its checkpoint's folder, so run a stays as it was); ``first``: run a's own overrides.
    Run a's console output is kept in ``root/a.stdout`` and ``root/a.stderr``."""
    checkpoint = script.removeprefix("train_").removesuffix(".py") + ".pt"
    proc = run_script(script, *overrides, *first, f"collector.total_frames={frames}", f"hydra.run.dir={root}/a")
    (root / "a.stdout").write_text(proc.stdout)
    (root / "a.stderr").write_text(proc.stderr)
    shutil.copytree(root / "a", root / "b")
    run_script(
        script,
        *overrides,
        f"collector.total_frames={then}",
        f"checkpoint.resume={root}/b/{checkpoint}",
        f"hydra.run.dir={root}/b",
    )
    return root


@pytest.fixture(scope="session")
def script_runner():
    return run_script
