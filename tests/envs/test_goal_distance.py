"""BoxGoalDistance: d_G(s) = |max(|s - c| - h, 0)| by hand and against numpy, in an env, its spec and refusals."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Composite, Unbounded
from torchrl.envs import Compose, DoubleToFloat, DTypeCastTransform, GymEnv, TransformedEnv, check_env_specs

from torchrl_multicalf.envs.goal_distance import BoxGoalDistance
from torchrl_multicalf.testing import ConstantActor, MockEnv

GOAL = ([1.0, 0.0, 0.0], [0.05, 0.05, 0.3])
SQRT_HALF = float(np.float32(np.sqrt(0.5)))  # d_G([0, 0]) for the box |s - [1, 1]| <= 0.5, in float32


def reference(state, center, half_widths) -> np.ndarray:
    """The same distance in float64 numpy, shape [..., 1]."""
    excess = np.maximum(np.abs(np.asarray(state, np.float64) - center) - half_widths, 0.0)
    return np.sqrt((excess**2).sum(-1, keepdims=True))


class TestDistance:
    def test_distance(self):
        t = BoxGoalDistance([0.0, 0.0], [1.0, 2.0])
        s = torch.tensor([[0.5, 0.5], [4.0, 0.0], [4.0, 6.0]])
        assert t.distance(s).flatten().tolist() == [0.0, 3.0, 5.0]

    def test_by_hand_off_centre(self):
        t = BoxGoalDistance([1.0, -2.0], [0.5, 1.0])
        # inside; on the face; below in x only (|-1 - 1| - 0.5 = 1.5); a corner (3, 4) away: 5
        s = torch.tensor([[1.2, -2.5], [1.5, -1.0], [-1.0, -2.0], [4.5, -7.0]])
        assert t.distance(s).tolist() == [[0.0], [0.0], [1.5], [5.0]]

    def test_against_numpy(self):
        rng = np.random.default_rng(0)
        c, h = np.array([0.5, -1.0, 2.0]), np.array([0.1, 1.0, 0.25])
        s = (c + h * rng.uniform(-2.5, 2.5, size=(8, 16, 3))).astype(np.float32)  # inside w.p. 0.4**3
        out = BoxGoalDistance(c, h).distance(torch.from_numpy(s))
        assert out.shape == (8, 16, 1) and out.dtype == torch.float32
        np.testing.assert_allclose(out.numpy(), reference(s, c, h), rtol=1e-6, atol=1e-6)
        assert 0 < int((out == 0).sum()) < out.numel()  # both inside and outside states were drawn

    def test_buffers(self):
        t = BoxGoalDistance([1, 2], [0.5, 0.25])
        assert set(t.state_dict()) == {"center", "half_widths"}
        assert t.center.dtype == t.half_widths.dtype == torch.float32
        assert t.center.tolist() == [1.0, 2.0] and t.half_widths.tolist() == [0.5, 0.25]
        assert t.in_keys == ["observation"] and t.out_keys == ["goal_distance"]


class TestInAnEnv:
    def env(self, **kw) -> TransformedEnv:
        return TransformedEnv(MockEnv([2, 3]), BoxGoalDistance([1.0, 1.0], [0.5, 0.5], **kw))

    def test_specs(self):
        check_env_specs(TransformedEnv(GymEnv("Pendulum-v1"), Compose(DoubleToFloat(), BoxGoalDistance(*GOAL))))

    def test_specs_on_the_mock_env(self):
        env = self.env()
        check_env_specs(env)
        spec = env.observation_spec["goal_distance"]
        assert isinstance(spec, Unbounded) and spec.shape == (2, 1) and spec.dtype == torch.float32

    def test_a_float64_state_gets_a_float64_distance_and_spec(self):
        # float32 before: distance() promoted to float64 against a float32 spec, which check_env_specs refuses
        cast = DTypeCastTransform(torch.float32, torch.float64, in_keys=["observation"])
        env = TransformedEnv(MockEnv([2, 3]), Compose(cast, BoxGoalDistance([1.0, 1.0], [0.5, 0.5])))
        check_env_specs(env)
        assert env.observation_spec["goal_distance"].dtype == torch.float64
        assert env.reset()["goal_distance"].dtype == torch.float64

    def test_reset_and_steps(self):
        # MockEnv's observation is [t, t] under the action 1; episodes of 2 and 3 steps, then a reset to [0, 0]
        env = self.env()
        assert env.reset()["goal_distance"].tolist() == [[SQRT_HALF], [SQRT_HALF]]
        ro = env.rollout(4, ConstantActor([1.0]), break_when_any_done=False)
        r = SQRT_HALF
        assert ro["goal_distance"].squeeze(-1).tolist() == [[r, 0.0, r, 0.0], [r, 0.0, r, r]]
        three = float(np.float32(1.5 * np.sqrt(2)))  # [3, 3]: 1.5 outside in both coordinates
        assert ro["next", "goal_distance"].squeeze(-1).tolist() == [[0.0, r, 0.0, r], [0.0, r, three, 0.0]]
        for key in ("observation", ("next", "observation")):
            goal_key = "goal_distance" if key == "observation" else ("next", "goal_distance")
            np.testing.assert_allclose(
                ro[goal_key].numpy(), reference(ro[key].numpy(), [1.0, 1.0], [0.5, 0.5]), rtol=1e-6
            )

    def test_custom_keys(self):
        t = BoxGoalDistance([0.0], [1.0], in_key=("agent", "obs"), out_key=("agent", "d"))
        assert t.in_keys == [("agent", "obs")] and t.out_keys == [("agent", "d")]
        spec = Composite(agent=Composite(obs=Unbounded(shape=(4, 1)), shape=(4,)), shape=(4,))
        out = t.transform_observation_spec(spec)
        assert out["agent", "d"].shape == (4, 1) and out["agent", "d"].dtype == torch.float32
        td = TensorDict({("agent", "obs"): torch.tensor([[0.5], [-3.0], [2.0], [1.0]])}, batch_size=[4])
        assert t(td)["agent", "d"].tolist() == [[0.0], [2.0], [1.0], [0.0]]

    def test_spec_shape_follows_the_batch(self):
        spec = Composite(observation=Unbounded(shape=(5, 2, 3)), shape=(5, 2))
        out = BoxGoalDistance([0.0] * 3, [1.0] * 3).transform_observation_spec(spec)
        assert out["goal_distance"].shape == (5, 2, 1)
        assert set(out.keys()) == {"observation", "goal_distance"}


class TestRefusals:
    @pytest.mark.parametrize(
        "center, half_widths, shapes",
        [
            ([0.0, 0.0], [1.0], "(2,), (1,)"),
            ([[0.0]], [[1.0]], "(1, 1), (1, 1)"),
            (0.0, 1.0, "(), ()"),
        ],
    )
    def test_shapes(self, center, half_widths, shapes):
        with pytest.raises(ValueError) as info:
            BoxGoalDistance(center, half_widths)
        assert str(info.value) == f"center and half_widths must be 1-d of equal length; got {shapes}."

    @pytest.mark.parametrize("half_widths", [[0.0], [-1.0], [1.0, 0.0], [float("nan")]])
    def test_half_widths_must_be_positive(self, half_widths):
        with pytest.raises(ValueError, match=r"^half_widths must be positive\.$"):
            BoxGoalDistance([0.0] * len(half_widths), half_widths)
