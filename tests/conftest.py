from __future__ import annotations

import pytest
import torch
import torch._inductor.config as inductor_config


@pytest.fixture
def eager_random_numbers(monkeypatch):
    """Compiled graphs draw random numbers as eager does (inductor's own RNG differs), from a fresh Dynamo cache."""
    monkeypatch.setattr(inductor_config, "fallback_random", True)
    torch._dynamo.reset()
