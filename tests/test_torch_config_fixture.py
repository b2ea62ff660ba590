"""The suite's torch-config fixtures leave torch's config as they found it (pytest 9.2's monkeypatch did not)."""

from __future__ import annotations

import torch._inductor.config as inductor_config


def test_eager_random_numbers_sets_fallback_random(eager_random_numbers):
    assert inductor_config.fallback_random is True


def test_eager_random_numbers_restores_the_option():
    # runs after the test above (file order): the option still exists and has its default again
    assert "fallback_random" in inductor_config.get_config_copy()
    assert inductor_config.fallback_random is False
