from __future__ import annotations

import os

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
