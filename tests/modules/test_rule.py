"""MultiCALFRule's counter-based coins against the formula they document, computed in numpy's unsigned arithmetic."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_multicalf import GeometricRelax
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.modules.rule import MultiCALFRule, counter_coins, episode_key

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


def reference_episode_key(observation: np.ndarray) -> np.ndarray:
    """The documented observation hash in uint64: each entry's float32 bits plus its position times the golden
    ratio, finalised; the sum of those, finalised again."""

    def mix(h):
        for _ in range(2):
            h = (((h >> np.uint64(16)) ^ h) * MIX) & MASK
        return (h >> np.uint64(16)) ^ h

    bits = observation.astype(np.float32).view(np.uint32).astype(np.uint64)
    position = np.arange(observation.shape[-1], dtype=np.uint64) * np.uint64(0x9E3779B9)
    return mix(mix((bits + position) & MASK).sum(-1, keepdims=True) & MASK).astype(np.int64)


def test_episode_key_matches_the_formula(keys_and_steps):
    keys, _ = keys_and_steps
    observation = keys.reshape(-1, 4)  # 5002 observations of 4 entries, NaN, inf and -0.0 among them
    assert torch.equal(episode_key(observation), torch.from_numpy(reference_episode_key(observation.numpy())))


def test_episode_key_sees_every_bit_and_position():
    obs = torch.tensor([[0.0, 1.0], [-0.0, 1.0], [1.0, 0.0], [0.0, float(np.nextafter(np.float32(1), np.float32(2)))]])
    assert len(set(episode_key(obs).flatten().tolist())) == 4
    # float64 observations fold their 64 bits; an int or bool observation is read as its values
    assert episode_key(obs.double()).dtype == torch.int64
    assert episode_key(torch.tensor([[1, 2]])).tolist() != episode_key(torch.tensor([[2, 1]])).tolist()
    with pytest.raises(ValueError, match=r"observation must be \[\*batch, obs_dim\]; got a tensor of shape \[\]"):
        episode_key(torch.tensor(1.0))


def test_published_start_states_never_collide():
    # the 100 published start states of each of the four control tasks: 400 distinct keys
    import gymnasium as gym

    import torchrl_multicalf.envs as envs

    starts = []
    for env_id, first in (
        ("Pendulum-v1", [20260801 + i for i in range(30)] + [20260831 + i for i in range(70)]),
        (envs.CARTPOLE_SWING_UP_ID, list(range(20260801, 20260901))),
        (envs.AUV_ID, list(range(20260801, 20260901))),
        (envs.ROBOT_ID, list(range(20260801, 20260901))),
    ):
        env = gym.make(env_id)
        obs = np.stack([env.reset(seed=seed)[0] for seed in first]).astype(np.float32)
        starts.append(episode_key(torch.from_numpy(obs)).flatten().tolist())
    assert [len(set(k)) for k in starts] == [100, 100, 100, 100]
    assert len({k for keys in starts for k in keys}) == 400


class TestCoinKey:
    """Counter coins keyed by the first observation (layout-free), with the batch position, or (before 2026-12) by
    the bits of V_b(S_0)."""

    @staticmethod
    def decide(rule, observation, value_base=None, steps=6):
        """``(coins(), forward's coins)`` of a batch whose envs start at ``observation``, along ``steps`` steps."""
        n = observation.shape[0]
        value_base = torch.zeros(n, 1) if value_base is None else value_base
        state = rule.zero_state(torch.Size([n]))
        coins, drawn = [], []
        for t in range(steps):
            is_init = torch.full((n, 1), t == 0)
            coins.append(rule.coins(is_init, state, value_base, observation))
            _, diag, state = rule(
                torch.ones(n, 1), -torch.ones(n, 1), value_base, value_base, is_init, state, observation=observation
            )
            drawn.append(diag["uniform"])
        return torch.cat(coins, -1), torch.cat(drawn, -1)

    def test_observation_key_is_layout_free_and_shares_coins_of_identical_starts(self):
        rule = MultiCALFRule(seed=5)
        starts = torch.tensor([[0.5, 1.0], [0.5, 1.0], [2.0, 1.0], [3.0, 1.0]])
        coins, drawn = self.decide(rule, starts)
        assert torch.equal(coins, drawn)  # coins() is what forward draws
        assert torch.equal(coins[0], coins[1])  # the documented cost: one initial observation, one coin sequence
        assert not torch.equal(coins[0], coins[2])
        # any layout: reversed order, or split into two batches (as two collector workers), the same coins per env
        assert torch.equal(self.decide(rule, starts.flip(0))[0], coins.flip(0))
        assert torch.equal(torch.cat([self.decide(rule, starts[:2])[0], self.decide(rule, starts[2:])[0]]), coins)

    def test_observation_key_ignores_the_critic(self):
        # distinct episodes with one (flat or clipped) critic value get distinct coins; the value changes nothing
        rule = MultiCALFRule(MultiCALFOptions.calf_wrapper(nu=0.1, relax=GeometricRelax(1.0, 0.9), seed=0))
        starts = torch.tensor([[0.1], [0.2], [0.3]])
        flat, drawn = self.decide(rule, starts, torch.full((3, 1), 5.0))  # all above the clip at 0
        assert torch.equal(flat, drawn) and len({tuple(r.tolist()) for r in flat}) == 3
        assert torch.equal(self.decide(rule, starts, torch.tensor([[-1.0], [-2.0], [7.0]]))[0], flat)
        assert bool((flat[:, 0] > 0).all())  # no start gets the coin 0.0 that always falls

    def test_observation_and_index_key_separates_identical_starts(self):
        rule = MultiCALFRule(seed=5, coin_key="observation_and_index")
        starts = torch.full((4, 2), 0.5)
        coins, drawn = self.decide(rule, starts)
        assert torch.equal(coins, drawn)
        assert len({tuple(row.tolist()) for row in coins}) == 4  # four envs, four coin sequences
        assert torch.equal(self.decide(rule, starts)[0], coins)  # the same seed and layout: the same coins
        # the price: a split batch renumbers the envs, so the second half repeats the first half's coins
        assert torch.equal(self.decide(rule, starts[2:])[0], coins[:2])

    def test_initial_value_key_as_before(self):
        # the key used before 2026-12: the float32 bits of V_b(S_0); identical values share coins whatever the state
        rule = MultiCALFRule(seed=5, coin_key="initial_value")
        starts = torch.tensor([[0.1], [0.2], [0.3]])
        coins, drawn = self.decide(rule, starts, torch.tensor([[0.5], [0.5], [2.0]]))
        assert torch.equal(coins, drawn) and torch.equal(coins[0], coins[1]) and not torch.equal(coins[0], coins[2])
        key = torch.tensor([[0.5], [0.5], [2.0]])
        assert torch.equal(coins[:, :1], counter_coins(5, key, torch.zeros(3, 1, dtype=torch.int64)))

    def test_initial_value_coins_are_the_clipped_values(self):
        # coins() keys on the value the rule compares (after value_clip), as forward does
        options = MultiCALFOptions.calf_wrapper(nu=0.1, relax=GeometricRelax(1.0, 0.9), seed=0)
        rule = MultiCALFRule(options.replace(coin_key="initial_value"))
        coins, drawn = self.decide(rule, torch.zeros(2, 1), torch.tensor([[3.0], [-1.0]]))
        assert torch.equal(coins, drawn)
        assert float(coins[0, 0]) == float(counter_coins(0, torch.zeros(1, 1), torch.zeros(1, 1, dtype=torch.int64)))

    def test_observation_needed(self):
        rule = MultiCALFRule(seed=5)
        state = rule.zero_state(torch.Size([1]))
        one = torch.ones(1, 1)
        with pytest.raises(ValueError, match="coin_key='observation' keys the coins of seed= by the episode's first"):
            rule(one, -one, one, one, one.bool(), state)

    def test_coin_key_needs_seed(self):
        with pytest.raises(ValueError, match="coin_key='observation_and_index' keys the counter-based coins of seed="):
            MultiCALFOptions(coin_key="observation_and_index")
        with pytest.raises(ValueError, match="coin_key must be one of"):
            MultiCALFOptions(seed=0, coin_key="state")
