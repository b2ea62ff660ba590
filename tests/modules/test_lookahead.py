"""LookaheadSelector: the higher-valued policy acts at each step; ties and non-finite values go to the alternative."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf.agents.loaders import load_ppo, load_td3
from torchrl_multicalf.envs import make_gym_env
from torchrl_multicalf.envs.simulator_state import SIMULATOR_STATE_KEY
from torchrl_multicalf.modules.lookahead import LookaheadSelector
from torchrl_multicalf.modules.simulator_critic import SimulatorCritic
from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv

UP, DOWN = ConstantActor([1.0]), ConstantActor([-1.0])
FLAT = LinearValue([0.0, 0.0])


class TestLookaheadSelector:
    def test_higher_value_acts(self):
        # base worth t - 1.5, alternative 0: the alternative at t = 0, 1, the base from t = 2 on
        selector = LookaheadSelector(UP, LinearValue([1.0, 0.0], bias=-1.5), DOWN, FLAT)
        rollout = MockEnv([3, 5]).rollout(5, selector, break_when_any_done=False)
        assert rollout["lookahead", "use_base"].squeeze(-1).tolist() == [
            [False, False, True, False, False],
            [False, False, True, True, True],
        ]
        assert rollout["action"].squeeze(-1).tolist() == [[-1.0, -1.0, 1.0, -1.0, -1.0], [-1.0, -1.0, 1.0, 1.0, 1.0]]
        assert rollout["lookahead", "value_base"].squeeze(-1).tolist() == [
            [-1.5, -0.5, 0.5, -1.5, -0.5],
            [-1.5, -0.5, 0.5, 1.5, 2.5],
        ]
        assert rollout["lookahead", "value_alt"].abs().sum().item() == 0.0
        assert not rollout["lookahead", "nonfinite"].any()

    def test_tie_goes_to_the_alternative(self):
        selector = LookaheadSelector(UP, LinearValue([1.0, 0.0], bias=-1.0), DOWN, FLAT)
        rollout = MockEnv([3]).rollout(3, selector)
        assert rollout["lookahead", "use_base"].flatten().tolist() == [False, False, True]

    @pytest.mark.parametrize("bad", [float("nan"), float("inf")])
    def test_nonfinite_value_falls_back_to_the_alternative(self, bad):
        selector = LookaheadSelector(UP, LinearValue([1.0, 0.0], bias=bad), DOWN, FLAT)
        rollout = MockEnv([3]).rollout(3, selector)
        assert rollout["lookahead", "use_base"].flatten().tolist() == [False, False, False]
        assert rollout["lookahead", "nonfinite"].flatten().tolist() == [True, True, True]
        assert rollout["action"].flatten().tolist() == [-1.0, -1.0, -1.0]

    def test_each_branch_sees_its_own_action(self):
        # Q-critics scoring their branch's action: base Q = 3 * a_b = 3, alternative Q = -2 * a_a = 2
        base_q = LinearValue([0.0, 0.0, 3.0], in_keys=["observation", "action"])
        alt_q = LinearValue([0.0, 0.0, -2.0], in_keys=["observation", "action"])
        td = TensorDict(observation=torch.zeros(2, 2), batch_size=[2])
        out = LookaheadSelector(UP, base_q, DOWN, alt_q)(td)
        assert out["lookahead", "value_base"].flatten().tolist() == [3.0, 3.0]
        assert out["lookahead", "value_alt"].flatten().tolist() == [2.0, 2.0]
        assert out["action"].flatten().tolist() == [1.0, 1.0]

    def test_keys(self):
        selector = LookaheadSelector(UP, FLAT, DOWN, FLAT, diagnostics_key="la")
        assert selector.in_keys == ["observation"]
        assert selector.out_keys == [
            "action",
            ("la", "use_base"),
            ("la", "nonfinite"),
            ("la", "value_base"),
            ("la", "value_alt"),
        ]

    def test_not_a_module(self):
        with pytest.raises(TypeError, match="alt_value must be a tensordict.nn.TensorDictModuleBase"):
            LookaheadSelector(UP, FLAT, DOWN, lambda td: td)

    def test_value_of_wrong_shape(self):
        td = TensorDict(observation=torch.zeros(2, 2), batch_size=[2])
        passthrough = ConstantActor([0.0, 0.0], out_key="state_value")  # a "critic" writing [*batch, 2]
        with pytest.raises(
            ValueError, match="base_value's value must have shape \\[\\*batch, 1\\] = \\[2, 1\\]; got \\[2, 2\\]"
        ):
            LookaheadSelector(UP, passthrough, DOWN, FLAT)(td)

    def test_actions_of_different_shapes(self):
        td = TensorDict(observation=torch.zeros(2, 2), batch_size=[2])
        with pytest.raises(ValueError, match="must have one shape; got \\[2, 2\\] and \\[2, 1\\]"):
            LookaheadSelector(ConstantActor([1.0, 1.0]), FLAT, DOWN, FLAT)(td)


@pytest.mark.mujoco
class TestSimulatedLookahead:
    def test_hopper_rollout(self):
        torch.set_num_threads(1)
        (td3, _), (ppo, _) = load_td3("checkpoints/hopper-v5/td3.pt"), load_ppo("checkpoints/hopper-v5/ppo.pt")
        selector = LookaheadSelector.simulated(td3, ppo, "Hopper-v5", horizon=4, gamma=0.99)
        assert isinstance(selector.base_value, SimulatorCritic) and selector.base_value.horizon == 4
        assert SIMULATOR_STATE_KEY in selector.in_keys
        env = make_gym_env("Hopper-v5", num_envs=3, seed=0, simulator_state=True)
        with set_exploration_type(ExplorationType.DETERMINISTIC):
            rollout = env.rollout(5, selector, break_when_any_done=False)
            for t in range(5):
                step = rollout[:, t].clone().exclude("action")
                value_base = selector.base_value(td3(step.clone()))["simulated_value"]
                value_alt = selector.alt_value(ppo(step.clone()))["simulated_value"]
                assert torch.equal(rollout["lookahead", "value_base"][:, t], value_base)
                assert torch.equal(rollout["lookahead", "value_alt"][:, t], value_alt)
                expected = torch.where(value_base > value_alt, td3(step.clone())["action"], ppo(step.clone())["action"])
                assert torch.equal(rollout["action"][:, t], expected)
        use_base = rollout["lookahead", "use_base"]
        assert torch.equal(use_base, rollout["lookahead", "value_base"] > rollout["lookahead", "value_alt"])
