"""RunningObservationNormalizer: VecNorm's statistics, updated per batch by the trainer, saved with the policy."""

from __future__ import annotations

import warnings

import pytest
import torch
from torchrl.envs import GymEnv, SerialEnv, TransformedEnv, VecNorm

from torchrl_multicalf.agents.observation_normalizer import ObservationNormalizer
from torchrl_multicalf.agents.running_normalizer import RunningObservationNormalizer


def reference(x: torch.Tensor, decay: float, eps: float):
    """VecNorm's recurrence written out: one step per time index, the envs' frames summed."""
    s = q = n = 0.0
    for t in range(x.shape[-2]):
        s = s * decay + x[..., t, :].double().sum(0)
        q = q * decay + (x[..., t, :].double() ** 2).sum(0)
        n = n * decay + x.shape[0]
    loc = s / n
    return loc.float(), (q / n - loc**2).clamp_min(eps).sqrt().float()


@pytest.mark.parametrize("decay", [1.0, 0.9, 0.99999])
def test_matches_the_recurrence_in_one_batch_or_many(decay):
    torch.manual_seed(0)
    x = torch.randn(3, 40, 4) * torch.tensor([1.0, 5.0, 0.01, 100.0]) + 2.0
    loc, scale = reference(x, decay, 1e-2)
    one = RunningObservationNormalizer(4, decay=decay)
    one.update(x)
    many = RunningObservationNormalizer(4, decay=decay)
    for chunk in x.split([7, 20, 13], dim=1):  # batches in time order
        many.update(chunk)
    for norm in (one, many):
        torch.testing.assert_close(norm.loc, loc, rtol=1e-6, atol=1e-6)
        torch.testing.assert_close(norm.scale, scale, rtol=1e-6, atol=1e-6)
    assert scale[2].item() == pytest.approx(0.1)  # the variance floor eps = 1e-2


def test_matches_vecnorm_on_a_batched_env():
    # VecNorm (out_keys apart, so the raw observations stay) sees the reset observation, then every next one
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vecnorm = VecNorm(in_keys=["observation"], out_keys=["observation_norm"], decay=0.99, eps=1e-2)
        env = TransformedEnv(SerialEnv(2, lambda: GymEnv("Pendulum-v1")), vecnorm)
        env.set_seed(0)
        ro = env.rollout(25)
    seen = torch.cat([ro["observation"][:, :1], ro["next", "observation"]], 1)
    norm = RunningObservationNormalizer(3, decay=0.99, eps=1e-2)
    norm.update(seen)
    torch.testing.assert_close(norm.loc, vecnorm.loc["observation"].float(), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(norm.scale, vecnorm.scale["observation"].float(), rtol=1e-5, atol=1e-6)


def test_identity_before_the_first_update_and_state_dict_round_trip():
    norm = RunningObservationNormalizer(2, clip=None)
    x = torch.tensor([[3.0, -4.0]])
    assert norm.normalize(x).tolist() == [[3.0, -4.0]]
    norm.update(torch.tensor([[1.0, 2.0], [3.0, 6.0]]))
    other = RunningObservationNormalizer(2, clip=None)
    other.load_state_dict(norm.state_dict())
    assert torch.equal(other.normalize(x), norm.normalize(x))
    assert sorted(norm.state_dict()) == ["count", "loc", "scale", "sum", "sum_sq"]
    assert isinstance(norm, ObservationNormalizer)  # usable wherever the frozen normaliser is


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"num_features": 0}, "num_features must be a positive int; got 0"),
        ({"num_features": 2, "decay": 0.0}, r"decay must be in \(0, 1\]; got 0.0"),
        ({"num_features": 2, "eps": 0.0}, r"eps must be positive \(a variance floor\); got 0.0"),
    ],
)
def test_bad_arguments(kwargs, message):
    with pytest.raises(ValueError, match=message):
        RunningObservationNormalizer(**kwargs)


def test_wrong_feature_count():
    with pytest.raises(ValueError, match=r"observation must end in 3 features; got shape \(5, 2\)"):
        RunningObservationNormalizer(3).update(torch.zeros(5, 2))
