from __future__ import annotations

import os
from pathlib import Path

# Inductor compiles a graph's C++ kernels in one process, not in a pool of compile workers: on the 2-core machine the
# suite runs one xdist worker per core, so a pool only adds its start-up and contends with the other worker (a cold
# compiled PPO update test, alone: 70 s -> 59 s of CPU). Set before torch is imported, and inherited by the scripts
# the tests run in fresh processes. Kernels and results are the same either way.
os.environ.setdefault("TORCHINDUCTOR_COMPILE_THREADS", "1")

import pytest
import torch
import torch._inductor.config as inductor_config


@pytest.fixture
def eager_random_numbers():
    """Compiled graphs draw random numbers as eager does (inductor's own RNG differs), from a fresh Dynamo cache.

    torch's config modules are patched with their own ``patch`` (never pytest's ``monkeypatch``: since pytest 9.2
    its undo restores from the module's ``__dict__``, where torch keeps no entries, and so deletes the option).
    """
    torch._dynamo.reset()
    with inductor_config.patch(fallback_random=True):
        yield
    torch._dynamo.reset()


#: The tests the quick tier (``pytest -m "not slow"``) leaves out, by node id prefix: those measured above 2.5 s
#: (``--durations=0`` of the whole suite, 2026-12-22, 2-core EPYC; ``tests/slow_tests.txt``), and whatever a
#: ``slow`` or ``mujoco`` mark already says. CI runs every test.
SLOW_TESTS = tuple(
    line.strip()
    for line in (Path(__file__).parent / "slow_tests.txt").read_text().splitlines()
    if line.strip() and not line.startswith("#")
)


def pytest_collection_modifyitems(config, items):
    for item in items:
        if item.nodeid.startswith(SLOW_TESTS):
            item.add_marker(pytest.mark.slow)
