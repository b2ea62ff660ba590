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


def pytest_collection_modifyitems(config, items):
    """Tests that share a module- or class-scoped fixture (a trained run, a loaded model) run on one xdist worker.

    Under ``pytest -n auto --dist loadgroup`` (the README's command) tests with the same ``xdist_group`` go to the
    same worker, so such a fixture is built once a session instead of once on every worker that gets one of its
    tests; the other tests are spread over the workers as they free up.
    """
    for item in items:
        defs = getattr(item, "_fixtureinfo", None)
        if defs is None:
            continue
        shared = [
            name
            for name, fixturedefs in defs.name2fixturedefs.items()
            if fixturedefs and fixturedefs[-1].scope in ("module", "class")
        ]
        if shared:
            item.add_marker(pytest.mark.xdist_group(name=item.module.__name__))
