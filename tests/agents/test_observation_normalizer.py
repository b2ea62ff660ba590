"""ObservationNormalizer: the affine map and clip, keys, buffers, validation, and VecNorm's statistics."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_multicalf.agents.observation_normalizer import ObservationNormalizer


def td(obs):
    obs = torch.as_tensor(obs, dtype=torch.float32)
    return TensorDict(observation=obs, batch_size=obs.shape[:-1])


class TestObservationNormalizer:
    def test_affine_map(self):
        norm = ObservationNormalizer(torch.tensor([1.0, -2.0]), torch.tensor([2.0, 0.5]))
        out = norm(td([[3.0, -1.0], [1.0, -2.0]]))
        assert out["observation_normalized"].tolist() == [[1.0, 2.0], [0.0, 0.0]]
        assert out["observation"].tolist() == [[3.0, -1.0], [1.0, -2.0]]  # the raw observation stays

    def test_clip(self):
        norm = ObservationNormalizer(torch.zeros(3), torch.ones(3), clip=2.5)
        assert norm.normalize(torch.tensor([-7.0, 1.0, 2.6])).tolist() == [-2.5, 1.0, 2.5]

    def test_no_clip(self):
        norm = ObservationNormalizer(torch.zeros(1), torch.full((1,), 0.001), clip=None)
        assert norm.normalize(torch.tensor([1.0])).tolist() == [pytest.approx(1000.0, rel=1e-6)]

    def test_default_clip_is_ten(self):
        norm = ObservationNormalizer(torch.zeros(1), torch.ones(1))
        assert norm.normalize(torch.tensor([-50.0, 50.0]).unsqueeze(-1)).flatten().tolist() == [-10.0, 10.0]

    def test_keys(self):
        norm = ObservationNormalizer(torch.zeros(2), torch.ones(2), in_key=("agent", "obs"), out_key="obs_n")
        assert norm.in_keys == [("agent", "obs")] and norm.out_keys == ["obs_n"]
        data = TensorDict({("agent", "obs"): torch.tensor([[4.0, -20.0]])}, batch_size=[1])
        assert norm(data)["obs_n"].tolist() == [[4.0, -10.0]]

    def test_batch_shapes(self):
        norm = ObservationNormalizer(torch.tensor([1.0]), torch.tensor([2.0]))
        out = norm(td(torch.arange(6.0).reshape(2, 3, 1)))["observation_normalized"]
        assert out.shape == (2, 3, 1)
        assert out.flatten().tolist() == [-0.5, 0.0, 0.5, 1.0, 1.5, 2.0]

    def test_statistics_are_float32_buffers(self):
        norm = ObservationNormalizer(torch.tensor([1.0], dtype=torch.float64), [2.0])
        assert dict(norm.named_buffers()).keys() == {"loc", "scale"}
        assert norm.loc.dtype == norm.scale.dtype == torch.float32
        restored = ObservationNormalizer(torch.zeros(1), torch.ones(1))
        restored.load_state_dict(norm.state_dict())
        assert restored.normalize(torch.tensor([5.0])).tolist() == [2.0]

    @pytest.mark.filterwarnings(
        "ignore:.*VecNorm.*:FutureWarning", "ignore:This class is to be deprecated:FutureWarning"
    )
    def test_matches_vecnorm_to_observation_norm(self):
        # the same map as VecNorm.to_observation_norm() + ClipTransform on a VecNorm'd env
        from torchrl.envs import ClipTransform, TransformedEnv, VecNorm

        from torchrl_multicalf.testing import ConstantActor, MockEnv

        env = TransformedEnv(MockEnv([5, 7]), VecNorm(in_keys=["observation"], decay=0.9))
        env.rollout(12, ConstantActor([0.3]), break_when_any_done=False)
        vecnorm = env.transform
        loc, scale = vecnorm.loc["observation"], vecnorm.scale["observation"]
        norm = ObservationNormalizer(loc, scale, clip=3.0)
        reference = TransformedEnv(MockEnv([5, 7]), vecnorm.to_observation_norm())
        reference.append_transform(ClipTransform(in_keys=["observation"], low=-3.0, high=3.0))
        raw = torch.tensor([[2.0, 0.6], [9.0, -4.0]])
        expected = reference.transform(td(raw.clone()))["observation"]
        assert torch.allclose(norm.normalize(raw), expected, rtol=1e-6, atol=1e-6)

    def test_mismatched_shapes(self):
        with pytest.raises(ValueError, match=r"loc and scale must have the same shape; got \(2,\) and \(3,\)"):
            ObservationNormalizer(torch.zeros(2), torch.ones(3))

    @pytest.mark.parametrize("scale", [[1.0, 0.0], [1.0, -1.0]])
    def test_non_positive_scale(self, scale):
        with pytest.raises(ValueError, match="scale must be strictly positive everywhere"):
            ObservationNormalizer(torch.zeros(2), torch.tensor(scale))

    @pytest.mark.parametrize("clip", [0.0, -1.0])
    def test_non_positive_clip(self, clip):
        with pytest.raises(ValueError, match=rf"clip must be positive or None; got {clip}\."):
            ObservationNormalizer(torch.zeros(1), torch.ones(1), clip=clip)
