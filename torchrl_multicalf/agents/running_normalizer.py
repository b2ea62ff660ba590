"""Observation normalisation whose statistics the trainer updates, carried inside the collection policy."""

from __future__ import annotations

import torch
from tensordict.utils import NestedKey

from torchrl_multicalf.agents.observation_normalizer import ObservationNormalizer

__all__ = ["RunningObservationNormalizer"]


class RunningObservationNormalizer(ObservationNormalizer):
    r"""A :class:`~torchrl_multicalf.agents.observation_normalizer.ObservationNormalizer` on running statistics.

    ``VecNorm`` keeps its statistics in the env, so each worker of a multi-process collector would
    normalise with its own. This module keeps them in the policy instead: the collector's workers run it
    frozen (its buffers travel with ``collector.update_policy_weights_()``), and the trainer calls
    :meth:`update` with each collected batch of raw observations, in time order. The statistics are
    ``VecNorm``'s exponentially decayed sums, updated as if frame by frame:
    :math:`S \leftarrow \gamma S + x`, :math:`Q \leftarrow \gamma Q + x^2`, :math:`N \leftarrow \gamma N + 1`,
    then ``loc`` :math:`= S / N` and ``scale`` :math:`= \sqrt{\max(Q / N - \mathrm{loc}^2, \epsilon)}` (``eps`` is
    a variance floor, as in ``VecNorm``). Before the first update it is the identity (``loc = 0``,
    ``scale = 1``). The statistics are buffers, so ``state_dict()`` saves and restores them.

    Args:
        num_features (int): observation size.

    Keyword Args:
        decay (float): :math:`\gamma` in ``(0, 1]``. Defaults to ``0.99999`` (``conf/ppo.yaml``).
        eps (float): variance floor. Defaults to ``1e-2``.
        clip (float or None): symmetric clip after normalising. Defaults to ``10.0``.
        in_key (NestedKey): raw observation. Defaults to ``"observation"``.
        out_key (NestedKey): normalised observation. Defaults to ``"observation_normalized"``.

    Examples:
        >>> norm = RunningObservationNormalizer(2, decay=1.0, eps=0.25)
        >>> norm.update(torch.tensor([[0.0, 1.0], [2.0, 1.0]]))   # two frames, in time order
        >>> norm.loc.tolist(), norm.scale.tolist()   # variances 1 and 0; the second is floored at 0.25
        ([1.0, 1.0], [1.0, 0.5])
        >>> norm.normalize(torch.tensor([3.0, 1.0])).tolist()
        [2.0, 0.0]
    """

    def __init__(
        self,
        num_features: int,
        *,
        decay: float = 0.99999,
        eps: float = 1e-2,
        clip: float | None = 10.0,
        in_key: NestedKey = "observation",
        out_key: NestedKey = "observation_normalized",
    ) -> None:
        if not isinstance(num_features, int) or num_features < 1:
            raise ValueError(f"num_features must be a positive int; got {num_features!r}.")
        if not 0.0 < decay <= 1.0:
            raise ValueError(f"decay must be in (0, 1]; got {decay!r}.")
        if not eps > 0:
            raise ValueError(f"eps must be positive (a variance floor); got {eps!r}.")
        super().__init__(torch.zeros(num_features), torch.ones(num_features), clip=clip, in_key=in_key, out_key=out_key)
        self.decay, self.eps = float(decay), float(eps)
        self.register_buffer("sum", torch.zeros(num_features, dtype=torch.float64))
        self.register_buffer("sum_sq", torch.zeros(num_features, dtype=torch.float64))
        self.register_buffer("count", torch.zeros((), dtype=torch.float64))

    @torch.no_grad()
    def update(self, observation: torch.Tensor) -> None:
        """Folds ``observation`` (``[..., T, num_features]``, time order along ``T``; leading dims are envs) in.

        Frames of different envs at the same time index get the same weight, as if a batched ``VecNorm``
        had seen them at that step.
        """
        if observation.dim() < 1 or observation.shape[-1] != self.loc.numel():
            raise ValueError(
                f"observation must end in {self.loc.numel()} features; got shape {tuple(observation.shape)}."
            )
        x = observation.detach().to(torch.float64)
        x = x.reshape(1, 1, -1) if x.dim() == 1 else x.reshape(-1, *x.shape[-2:])  # [envs, T, features]
        steps = x.shape[-2]
        # weight of the frame at time index i after the whole batch: decay ** (steps - 1 - i)
        w = self.decay ** torch.arange(steps - 1, -1, -1, dtype=torch.float64)
        carry = self.decay**steps
        self.sum.mul_(carry).add_((w[:, None] * x).sum((0, 1)))
        self.sum_sq.mul_(carry).add_((w[:, None] * x * x).sum((0, 1)))
        self.count.mul_(carry).add_(w.sum() * x.shape[0])
        loc = self.sum / self.count
        var = (self.sum_sq / self.count - loc * loc).clamp_min(self.eps)
        self.loc.copy_(loc.float())
        self.scale.copy_(var.sqrt().float())
