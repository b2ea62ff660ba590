"""Frozen observation normalisation, carried inside a policy instead of the env."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["ObservationNormalizer"]


class ObservationNormalizer(TensorDictModuleBase):
    """``clip((obs - loc) / scale, -clip, clip)``, written to ``out_key``.

    PPO trains on a ``VecNorm``-normalised env, while Multi-CALF feeds both policies the same raw
    observation. This module freezes the training statistics (the same affine map as
    ``VecNorm.to_observation_norm()`` followed by ``ClipTransform``) so the PPO actor and value
    modules carry their own normalisation, and both read the raw ``"observation"``.

    Args:
        loc (torch.Tensor): per-feature mean.
        scale (torch.Tensor): per-feature standard deviation (strictly positive).

    Keyword Args:
        clip (float or None): symmetric clip after normalising. Defaults to ``10.0``.
        in_key (NestedKey): raw observation. Defaults to ``"observation"``.
        out_key (NestedKey): normalised observation. Defaults to ``"observation_normalized"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> norm = ObservationNormalizer(torch.tensor([1.0, 0.0]), torch.tensor([2.0, 0.01]), clip=10.0)
        >>> norm(TensorDict(observation=torch.tensor([3.0, 1.0])))["observation_normalized"]
        tensor([ 1., 10.])
    """

    def __init__(
        self,
        loc: torch.Tensor,
        scale: torch.Tensor,
        *,
        clip: float | None = 10.0,
        in_key: NestedKey = "observation",
        out_key: NestedKey = "observation_normalized",
    ) -> None:
        super().__init__()
        loc = torch.as_tensor(loc, dtype=torch.float32)
        scale = torch.as_tensor(scale, dtype=torch.float32)
        if loc.shape != scale.shape:
            raise ValueError(
                f"loc and scale must have the same shape; got {tuple(loc.shape)} and {tuple(scale.shape)}."
            )
        if not bool((scale > 0).all()):
            raise ValueError("scale must be strictly positive everywhere.")
        if clip is not None and clip <= 0:
            raise ValueError(f"clip must be positive or None; got {clip!r}.")
        self.register_buffer("loc", loc)
        self.register_buffer("scale", scale)
        self.clip = clip
        self.in_keys = [in_key]
        self.out_keys = [out_key]

    def normalize(self, observation: torch.Tensor) -> torch.Tensor:
        """The normalised observation (``forward`` without the tensordict)."""
        obs = (observation - self.loc) / self.scale
        return obs if self.clip is None else obs.clamp(-self.clip, self.clip)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.normalize(tensordict.get(self.in_keys[0])))
        return tensordict
