"""The names of Multi-CALF's state and diagnostics, their specs, and the state primer."""

from __future__ import annotations

import torch
from torchrl.data import Unbounded
from torchrl.envs import TransformedEnv, check_env_specs

from torchrl_multicalf.keys import DIAGNOSTIC_KEYS, STATE_KEYS, make_state_primer, state_specs
from torchrl_multicalf.modules.rule import MultiCALFRule
from torchrl_multicalf.testing import MockEnv


def test_state_keys():
    assert STATE_KEYS == ("v_dagger_base", "v_dagger_alt", "step", "base_count", "value_base_init", "episode_key")


def test_diagnostic_keys():
    assert DIAGNOSTIC_KEYS == (
        "use_base",
        "choice",
        "rho",
        "value_base",
        "value_alt",
        "uniform",
        "nonfinite",
        "action_base",
        "action_alt",
    )


def test_state_specs():
    specs = state_specs()
    assert list(specs) == list(STATE_KEYS)
    assert {name: spec.dtype for name, spec in specs.items()} == {
        "v_dagger_base": torch.float32,
        "v_dagger_alt": torch.float32,
        "step": torch.int64,
        "base_count": torch.int64,
        "value_base_init": torch.float32,
        "episode_key": torch.int64,
    }
    assert {spec.shape for spec in specs.values()} == {torch.Size([1])}


def test_rule_zero_state_matches_the_specs():
    state = MultiCALFRule().zero_state(torch.Size([3]))
    specs = state_specs()
    for name in STATE_KEYS:
        assert state[name].dtype == specs[name].dtype
        assert state[name].shape == (3, 1)
        assert not state[name].any()


class TestMakeStatePrimer:
    def test_registers_zeros_at_reset(self):
        env = TransformedEnv(MockEnv([2, 3]), make_state_primer())
        check_env_specs(env)
        td = env.reset()
        for name in STATE_KEYS:
            value = td["multicalf", name]
            assert value.shape == (2, 1)
            assert value.dtype == (torch.int64 if name in ("step", "base_count", "episode_key") else torch.float32)
            assert value.tolist() == [[0], [0]]

    def test_nested_state_key_and_extra_specs(self):
        primer = make_state_primer(("agent", "calf"), extra_specs={"trace": Unbounded(shape=(3,))})
        td = TransformedEnv(MockEnv([2, 3]), primer).reset()
        assert sorted(td["agent", "calf"].keys()) == sorted([*STATE_KEYS, "trace"])
        assert td["agent", "calf", "trace"].shape == (2, 3)
        assert td["agent", "calf", "trace"].tolist() == [[0.0] * 3] * 2

    def test_unbatched_env(self):
        td = TransformedEnv(MockEnv(4), make_state_primer()).reset()
        assert td["multicalf", "step"].shape == (1,)

    def test_resets_only_finished_envs(self):
        # the primer writes zeros for the envs that reset and leaves the others' state alone
        env = TransformedEnv(MockEnv([1, 3]), make_state_primer())
        td = env.reset()
        td["multicalf", "step"] = torch.tensor([[5], [7]])
        td["action"] = torch.zeros(2, 1)
        _, td = env.step_and_maybe_reset(td)
        assert td["multicalf", "step"].tolist() == [[0], [7]]

    def test_device(self):
        primer = make_state_primer(device="cpu")
        assert primer.primers["multicalf", "step"].device == torch.device("cpu")
        assert primer.primers["multicalf", "v_dagger_base"].device == torch.device("cpu")
