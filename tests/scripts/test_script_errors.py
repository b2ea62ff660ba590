"""One error behaviour for every Hydra script: one line naming the config key, the traceback with HYDRA_FULL_ERROR=1."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from .conftest import ROOT

pytestmark = pytest.mark.mujoco

CASES = [
    (
        "evaluate.py",
        ["agents.base_reduce=median"],
        "evaluation failed (overrides: agents.base_reduce=median): ConfigError: agents.base_reduce must be one of "
        "('min', 'mean', 'max'); got 'median'.",
    ),
    (
        "train_td3.py",
        ["--config-name", "td3_guarded", "multicalf.base_reduce=median"],
        "training failed (overrides: multicalf.base_reduce=median): ConfigError: multicalf.base_reduce must be one "
        "of ('min', 'mean', 'max'); got 'median'.",
    ),
    (
        "train_ppo.py",
        ["collector.workers=0"],
        "training failed (overrides: collector.workers=0): ValueError: collector.workers must be a positive int; "
        "got 0.",
    ),
]


def launch(script: str, overrides: list[str], run_dir, *, full_error: bool) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "HYDRA_FULL_ERROR"}
    env["RL_WARNINGS"] = "0"
    if full_error:
        env["HYDRA_FULL_ERROR"] = "1"
    return subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *overrides, f"hydra.run.dir={run_dir}"],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        env=env,
    )


@pytest.mark.parametrize(("script", "overrides", "message"), CASES, ids=[c[0] for c in CASES])
def test_one_line_naming_the_key(tmp_path, script, overrides, message):
    run = tmp_path / "run"
    proc = launch(script, overrides, run, full_error=False)
    assert proc.returncode == 1
    output = proc.stdout + proc.stderr
    assert "Traceback" not in output and "Error executing job" not in output
    errors = [line for line in output.splitlines() if "ERROR" in line]
    assert len(errors) == 1 and errors[0].endswith(f"[torchrl_multicalf][ERROR] - {message}")
    # the run wrote nothing: no run folder is left behind (a multirun's evaluate job keeps its error.txt for
    # scripts/aggregate.py: tests/scripts/test_sweeps.py::test_joblib_grid_with_a_failed_run)
    assert not run.exists()


@pytest.mark.parametrize(("script", "overrides", "message"), CASES[1:], ids=[c[0] for c in CASES[1:]])
def test_full_error_shows_the_traceback(tmp_path, script, overrides, message):
    proc = launch(script, overrides, tmp_path, full_error=True)
    assert proc.returncode == 1
    assert "Traceback (most recent call last)" in proc.stderr
    assert message in proc.stdout
