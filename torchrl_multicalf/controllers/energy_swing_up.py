"""An energy-based swing-up controller with a PD catch for Gymnasium's ``Pendulum-v1``."""

from __future__ import annotations

import math

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["EnergySwingUpController"]


class EnergySwingUpController(TensorDictModuleBase):
    r"""Goal-reaching alternative policy for ``Pendulum-v1``: pump energy, then catch upright.

    With ``Pendulum-v1``'s dynamics :math:`\ddot\theta = \tfrac{3g}{2l}\sin\theta + \tfrac{3}{ml^2}u`
    (:math:`\theta = 0` upright), the energy relative to upright at rest is
    :math:`E = \tfrac12\dot\theta^2 + \tfrac{3g}{2l}(\cos\theta - 1)` and
    :math:`\dot E = \tfrac{3}{ml^2}\,u\,\dot\theta`. Away from upright the controller applies
    :math:`u = -k\,\mathrm{sign}(\dot\theta E)`, which drives :math:`E \to 0`; within
    ``catch_angle`` of upright and below ``catch_speed`` it switches to the PD law
    :math:`u = -k_p \sin\theta - k_d \dot\theta`. A state with :math:`\dot\theta E = 0` outside
    the catch region (e.g. hanging at rest) gets a kick of ``+gain``. Torques are clipped to
    ``max_torque``. The design and the default gains are those used for this task in the CALF
    literature (see ``REFERENCE_NUMBERS.md``).

    Keyword Args:
        gain (float): swing-up torque magnitude. Defaults to ``0.6``.
        kp (float): PD proportional gain. Defaults to ``12.0``.
        kd (float): PD derivative gain. Defaults to ``4.0``.
        catch_angle (float): half-width of the catch region, radians. Defaults to ``pi / 10``.
        catch_speed (float): maximum :math:`|\dot\theta|` for the catch. Defaults to ``0.2``.
        max_torque (float): torque clip. Defaults to ``2.0`` (``Pendulum-v1``'s bound).
        g (float): gravity of the env. Defaults to ``10.0``.
        length (float): pole length. Defaults to ``1.0``.
        mass (float): pole mass. Defaults to ``1.0``.
        observation_key (NestedKey): ``[cos, sin, theta_dot]`` input. Defaults to ``"observation"``.
        action_key (NestedKey): torque output, shape ``[..., 1]``. Defaults to ``"action"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> ctrl = EnergySwingUpController()
        >>> obs = torch.tensor([[-1.0, 0.0, 0.5], [1.0, 0.0, 0.1]])   # hanging and swinging; upright and slow
        >>> ctrl(TensorDict(observation=obs, batch_size=[2]))["action"].flatten().tolist()
        [0.6000000238418579, -0.4000000059604645]
    """

    def __init__(
        self,
        *,
        gain: float = 0.6,
        kp: float = 12.0,
        kd: float = 4.0,
        catch_angle: float = math.pi / 10,
        catch_speed: float = 0.2,
        max_torque: float = 2.0,
        g: float = 10.0,
        length: float = 1.0,
        mass: float = 1.0,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__()
        for name, value in (("gain", gain), ("max_torque", max_torque), ("length", length), ("mass", mass)):
            if not value > 0:
                raise ValueError(f"{name} must be positive; got {value!r}.")
        self.gain, self.kp, self.kd = float(gain), float(kp), float(kd)
        self.cos_catch = math.cos(catch_angle)
        self.catch_speed = float(catch_speed)
        self.max_torque = float(max_torque)
        self.omega2 = 3.0 * g / (2.0 * length)
        self.in_keys = [observation_key]
        self.out_keys = [action_key]

    def energy(self, observation: torch.Tensor) -> torch.Tensor:
        """Energy relative to upright at rest, shape ``[..., 1]`` (0 upright, ``-2 * 3g/2l`` hanging)."""
        cos, thdot = observation[..., :1], observation[..., 2:3]
        return 0.5 * thdot**2 + self.omega2 * (cos - 1.0)

    def torque(self, obs: torch.Tensor) -> torch.Tensor:
        """The torque for observations ``obs`` (``forward`` without the tensordict)."""
        cos, sin, thdot = obs[..., :1], obs[..., 1:2], obs[..., 2:3]
        pump = -self.gain * torch.sign(thdot * self.energy(obs))
        pump = torch.where(pump == 0, torch.full_like(pump, self.gain), pump)
        catch = (cos > self.cos_catch) & (thdot.abs() <= self.catch_speed)
        pd = -self.kp * sin - self.kd * thdot
        return torch.where(catch, pd, pump).clamp(-self.max_torque, self.max_torque)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.torque(tensordict.get(self.in_keys[0])))
        return tensordict
