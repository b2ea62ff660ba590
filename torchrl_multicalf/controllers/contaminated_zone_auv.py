"""The surfacing PD law of the contaminated-zone AUV task."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["ContaminatedZoneAUVController"]


class ContaminatedZoneAUVController(TensorDictModuleBase):
    r"""Goal-reaching alternative policy for ``torchrl_multicalf/ContaminatedZoneAUV-v0``: rise to the hole.

    From the observation :math:`[x, y, \cos\theta, \sin\theta, v_x, v_y, \omega]` a world-frame force
    holds the vehicle's weight and drives it to a point ``margin`` above the surface, centred on the hole,

    .. math::

        F_y = m g' + k_y (y_{top} + \mathrm{margin} - y) - d_y v_y, \qquad F_x = -k_x x - d_x v_x,

    and is turned into the body frame and clipped to the thrusters,
    :math:`F_{long} = \mathrm{clip}(\cos\theta F_x + \sin\theta F_y, \pm 1)`,
    :math:`F_{lat} = \mathrm{clip}(-\sin\theta F_x + \cos\theta F_y, \pm 0.5)`. The defaults are the
    published fallback that gives the published rows (``kp_y = 0.6``, ``margin = 0.1``; an older version
    with ``kp_y = 2.0`` and no margin scores -575.2 instead of -660.17). The arithmetic is in the
    observation's dtype (float32, as published), so the published trials are reproduced bit for bit.
    The controller ignores the zone: its value comes from its returns, not from a certificate.

    Keyword Args:
        kp_x (float): :math:`k_x`. Defaults to ``1.5``.
        kd_x (float): :math:`d_x`. Defaults to ``0.8``.
        kp_y (float): :math:`k_y`. Defaults to ``0.6``.
        kd_y (float): :math:`d_y`. Defaults to ``1.2``.
        margin (float): the target's height above the surface. Defaults to ``0.1``.
        top (float): the surface :math:`y_{top}`. Defaults to ``4.0``.
        weight (float): :math:`m g'`, the net downward force the law compensates (mass 1 times 0.5).
            Defaults to ``0.5``.
        max_long (float): the clip of :math:`F_{long}`. Defaults to ``1.0``.
        max_lat (float): the clip of :math:`F_{lat}`. Defaults to ``0.5``.
        observation_key (NestedKey): the ``[..., 7]`` input. Defaults to ``"observation"``.
        action_key (NestedKey): the ``[..., 2]`` thrusts. Defaults to ``"action"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> ctrl = ContaminatedZoneAUVController()
        >>> obs = torch.tensor([[0.0, 4.0, 0.0, 1.0, 0.0, 0.0, 0.0],   # pointing up under the hole: hover up
        ...                     [1.0, 2.0, 1.0, 0.0, 0.0, 0.0, 0.0]])  # pointing right, off-centre: saturated
        >>> ctrl(TensorDict(observation=obs, batch_size=[2]))["action"].tolist()
        [[0.559999942779541, 0.0], [-1.0, 0.5]]
    """

    def __init__(
        self,
        *,
        kp_x: float = 1.5,
        kd_x: float = 0.8,
        kp_y: float = 0.6,
        kd_y: float = 1.2,
        margin: float = 0.1,
        top: float = 4.0,
        weight: float = 0.5,
        max_long: float = 1.0,
        max_lat: float = 0.5,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__()
        for name, value in (("max_long", max_long), ("max_lat", max_lat)):
            if not value > 0:
                raise ValueError(f"{name} must be positive; got {value!r}.")
        self.kp_x, self.kd_x, self.kp_y, self.kd_y = kp_x, kd_x, kp_y, kd_y
        self.margin, self.top, self.weight = margin, top, weight
        self.max_long, self.max_lat = max_long, max_lat
        self.in_keys = [observation_key]
        self.out_keys = [action_key]

    def thrust(self, observation: torch.Tensor) -> torch.Tensor:
        """The thrusts ``[..., 2]`` for observations ``[..., 7]`` (``forward`` without the tensordict)."""
        if observation.shape[-1] != 7:
            raise ValueError(
                f"the observation must be [x, y, cos, sin, v_x, v_y, omega] (last dim 7); got shape "
                f"{tuple(observation.shape)}."
            )
        x, y, cos, sin = observation[..., 0:1], observation[..., 1:2], observation[..., 2:3], observation[..., 3:4]
        v_x, v_y = observation[..., 4:5], observation[..., 5:6]
        # the published order of operations (float32): the target height first, then the gains
        force_y = self.weight + self.kp_y * (self.top + self.margin - y) - self.kd_y * v_y
        force_x = -self.kp_x * x - self.kd_x * v_x
        force_long = (cos * force_x + sin * force_y).clamp(-self.max_long, self.max_long)
        force_lat = (-sin * force_x + cos * force_y).clamp(-self.max_lat, self.max_lat)
        return torch.cat([force_long, force_lat], dim=-1)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.thrust(tensordict.get(self.in_keys[0])))
        return tensordict
