from __future__ import annotations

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
