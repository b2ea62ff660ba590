"""MultiCALFRule's counter-based coins against the formula they document, computed in numpy's unsigned arithmetic."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_multicalf.modules.rule import counter_coins

MASK = np.uint64(0xFFFFFFFF)
MIX = np.uint64(0x45D9F3B)


def reference_coins(seed: int, key: np.ndarray, step: np.ndarray) -> np.ndarray:
    """The documented hash in uint64: the key's float32 bits, the step and the seed mixed, then one finaliser."""
    bits = key.astype(np.float32).view(np.uint32).astype(np.uint64)
    steps = step.astype(np.uint64) & MASK
    h = (bits * MIX + steps * np.uint64(0x2C1B3C6D) + (np.uint64(seed * 0x297A2D39 & 0xFFFFFFFF))) & MASK
    for _ in range(2):
        h = (((h >> np.uint64(16)) ^ h) * MIX) & MASK
    h = (h >> np.uint64(16)) ^ h
    return (h >> np.uint64(8)).astype(np.float64) * 2.0**-24


@pytest.fixture(scope="module")
def keys_and_steps():
    g = torch.Generator().manual_seed(0)
    n = 20_000
    magnitude = 10.0 ** torch.randint(-30, 30, (n, 1), generator=g).float()
    special = torch.tensor([float("nan"), float("inf"), -float("inf"), 0.0, -0.0, 3.4e38, -3.4e38, 1e-45]).unsqueeze(-1)
    keys = torch.cat([torch.randn(n, 1, generator=g) * magnitude, special])
    steps = torch.cat(
        [
            torch.randint(0, 2**20, (n // 2, 1), generator=g),
            torch.randint(0, 2**40, (n // 2, 1), generator=g),
            torch.zeros(8, 1, dtype=torch.int64),
        ]
    )
    return keys, steps


@pytest.mark.parametrize("seed", [0, 7, -3, 2**40 + 5])
def test_counter_coins_match_the_formula(keys_and_steps, seed):
    keys, steps = keys_and_steps  # negative keys have sign-extended bits: the hash keeps their low 32
    expected = torch.from_numpy(reference_coins(seed, keys.numpy(), steps.numpy()))
    assert torch.equal(counter_coins(seed, keys, steps, dtype=torch.float64), expected)
    assert torch.equal(counter_coins(seed, keys, steps), expected.float())
    assert torch.equal(counter_coins(seed, keys, steps, dtype=torch.float16), expected.half())
    # a float64 key is hashed by its float32 value, an int32 step as int64
    small = steps % 1000
    assert torch.equal(counter_coins(seed, keys.double(), small.int()), counter_coins(seed, keys, small))


def test_counter_coins_pinned_values():
    # the coins of the docs' seeded examples: a change of the hash changes every seeded result
    key = torch.tensor([[0.5], [-2.0], [0.0]])
    step = torch.tensor([[0], [3], [1000]])
    assert counter_coins(0, key, step).flatten().tolist() == [0.95196932554245, 0.8279087543487549, 0.9221121072769165]
