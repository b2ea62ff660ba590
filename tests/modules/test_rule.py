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


class TestCoinKey:
    """Counter coins keyed by the state (layout-free) or by the state and the batch position."""

    @staticmethod
    def decide(rule, value_base_init, steps=6):
        """Coins of a batch whose envs all started at ``value_base_init`` (one per env), along ``steps`` steps."""
        n = value_base_init.shape[0]
        state = rule.zero_state(torch.Size([n]))
        coins = []
        for t in range(steps):
            is_init = torch.full((n, 1), t == 0)
            coins.append(rule.coins(is_init, state, value_base_init))
            _, _, state = rule(torch.ones(n, 1), -torch.ones(n, 1), value_base_init, value_base_init, is_init, state)
        return torch.cat(coins, -1)

    def test_state_key_is_layout_free_and_shares_coins_of_identical_starts(self):
        from torchrl_multicalf.modules.rule import MultiCALFRule

        rule = MultiCALFRule(seed=5)
        starts = torch.tensor([[0.5], [0.5], [2.0], [3.0]])
        coins = self.decide(rule, starts)
        assert torch.equal(coins[0], coins[1])  # the documented cost: one initial state, one coin sequence
        assert not torch.equal(coins[0], coins[2])
        # any layout: reversed order, or split into two batches (as two collector workers), the same coins per env
        assert torch.equal(self.decide(rule, starts.flip(0)), coins.flip(0))
        assert torch.equal(torch.cat([self.decide(rule, starts[:2]), self.decide(rule, starts[2:])]), coins)

    def test_state_and_index_key_separates_identical_starts(self):
        from torchrl_multicalf.modules.rule import MultiCALFRule

        rule = MultiCALFRule(seed=5, coin_key="state_and_index")
        starts = torch.full((4, 1), 0.5)
        coins = self.decide(rule, starts)
        assert len({tuple(row.tolist()) for row in coins}) == 4  # four envs, four coin sequences
        assert torch.equal(self.decide(rule, starts), coins)  # the same seed and layout: the same coins
        # the price: a split batch renumbers the envs, so the second half repeats the first half's coins
        assert torch.equal(self.decide(rule, starts[2:]), coins[:2])

    def test_coin_key_needs_seed(self):
        from torchrl_multicalf.modules.options import MultiCALFOptions

        with pytest.raises(ValueError, match="coin_key='state_and_index' keys the counter-based coins of seed="):
            MultiCALFOptions(coin_key="state_and_index")
        with pytest.raises(ValueError, match="coin_key must be one of"):
            MultiCALFOptions(seed=0, coin_key="index")
