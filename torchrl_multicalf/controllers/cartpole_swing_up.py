"""The energy-pumping swing-up with a PD catch for the cart-pole swing-up task."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase
from tensordict.utils import NestedKey

__all__ = ["CartPoleSwingUpController"]


class CartPoleSwingUpController(TensorDictModuleBase):
    r"""Goal-reaching alternative policy for ``torchrl_multicalf/CartPoleSwingUp-v0``: pump energy, then catch.

    From the observation :math:`[x, \dot x, \cos\theta, \sin\theta, \dot\theta]`
    (:math:`\theta = \mathrm{atan2}(\sin\theta, \cos\theta)`, 0 upright), with the pole's inertia
    :math:`J = \tfrac43 m l^2` and its energy relative to upright at rest
    :math:`E = \tfrac12 J \dot\theta^2 + m l g (\cos\theta - 1)`, the swing-up asks for the cart
    acceleration :math:`a^* = k_E (E \cos\theta\,\dot\theta - c\,\dot x) - k_x (x - d \sin\theta)`
    and applies the force that produces it,

    .. math::

        u_E = (M + m)\,a^* - m l \sin\theta\,\dot\theta^2 + \cos\theta\, m l\,(g \sin\theta - a^*) / J,

    while near upright the PD law
    :math:`u_{PD} = k_\theta \theta + k_{x}' x + k_{\dot\theta} \dot\theta + k_{\dot x} \dot x` catches
    the pole. The two are blended, :math:`u = (1 - w) u_E + w\,u_{PD}`, by the smoothstep
    :math:`w = s^2 (3 - 2 s)` of :math:`s = \mathrm{clip}((\cos\theta - c_0) / (c_1 - c_0), 0, 1)`.
    When the cart runs fast far from the centre (:math:`|\dot x| > 4.5` and :math:`|x| > 0.75`) a
    brake :math:`u = -10\,\mathrm{sign}(\dot x)` replaces it. The force sent is
    :math:`\mathrm{clip}(u + 2.3, -10, 10)`. The design and every constant are the published
    fallback of the CALF wrapper's cart-pole (see ``docs/results/control_tasks.md``); the
    arithmetic is in the observation's dtype (float32), as published, up to the offset and the clip: the published
    controller's brake promotes its force to float64 there (NumPy's ``where`` of Python floats), and
    ``action_dtype=torch.float64`` does the same, which reproduces the published trials bit for bit on the
    env's float64 dynamics. The default keeps the observation's dtype, what a TorchRL env's float32 action spec
    takes.

    Keyword Args:
        energy_gain (float): :math:`k_E`. Defaults to ``2.2``.
        cart_damping (float): :math:`c`. Defaults to ``0.6``.
        position_gain (float): :math:`k_x`. Defaults to ``1.0``.
        lead (float): :math:`d`, the cart's target offset per unit :math:`\sin\theta`. Defaults to ``4.10``.
        pd_gains (tuple of float): :math:`(k_\theta, k_x', k_{\dot\theta}, k_{\dot x})`.
            Defaults to ``(81.648, 8.4735, 21.756, 11.739)``.
        blend (tuple of float): :math:`(c_0, c_1)`, the :math:`\cos\theta` interval of the blend.
            Defaults to ``(0.77, 0.87)``.
        brake_speed (float): the :math:`|\dot x|` above which the brake acts. Defaults to ``4.5``.
        brake_position (float): the :math:`|x|` above which the brake acts. Defaults to ``0.75``.
        brake_force (float): the brake's magnitude. Defaults to ``10.0``.
        offset (float): added to the force before the clip. Defaults to ``2.3``.
        max_force (float): the clip. Defaults to ``10.0``.
        cart_mass (float): the env's cart mass :math:`M`. Defaults to ``1.0``.
        pole_mass (float): the env's pole mass :math:`m`. Defaults to ``0.1``.
        half_length (float): the env's pole half-length :math:`l`. Defaults to ``0.5``.
        g (float): the env's gravity. Defaults to ``9.8``.
        action_dtype (torch.dtype, optional): the dtype of the offset, the clip and the force; ``torch.float64``
            is the published precision. Defaults to ``None`` (the observation's dtype).
        observation_key (NestedKey): the ``[x, x_dot, cos, sin, theta_dot]`` input. Defaults to ``"observation"``.
        action_key (NestedKey): the force, shape ``[..., 1]``. Defaults to ``"action"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> ctrl = CartPoleSwingUpController()
        >>> obs = torch.tensor([[0.0, 0.0, 1.0, 0.0, 0.0],    # upright at rest: PD gives 0, plus the offset
        ...                     [1.0, 5.0, -1.0, 0.0, 0.0]])  # fast and far out: the brake, plus the offset
        >>> ctrl(TensorDict(observation=obs, batch_size=[2]))["action"].flatten().tolist()
        [2.299999952316284, -7.699999809265137]
        >>> CartPoleSwingUpController(action_dtype=torch.float64)(TensorDict(observation=obs, batch_size=[2]))[
        ...     "action"].flatten().tolist()   # the published precision: the offset added in float64
        [2.3, -7.7]
    """

    def __init__(
        self,
        *,
        energy_gain: float = 2.2,
        cart_damping: float = 0.6,
        position_gain: float = 1.0,
        lead: float = 4.10,
        pd_gains: tuple[float, float, float, float] = (81.648, 8.4735, 21.756, 11.739),
        blend: tuple[float, float] = (0.77, 0.87),
        brake_speed: float = 4.5,
        brake_position: float = 0.75,
        brake_force: float = 10.0,
        offset: float = 2.3,
        max_force: float = 10.0,
        cart_mass: float = 1.0,
        pole_mass: float = 0.1,
        half_length: float = 0.5,
        g: float = 9.8,
        action_dtype: torch.dtype | None = None,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
    ) -> None:
        super().__init__()
        for name, value in (
            ("max_force", max_force),
            ("cart_mass", cart_mass),
            ("pole_mass", pole_mass),
            ("half_length", half_length),
        ):
            if not value > 0:
                raise ValueError(f"{name} must be positive; got {value!r}.")
        if len(pd_gains) != 4:
            raise ValueError(
                f"pd_gains must be four gains (theta, x, theta_dot, x_dot); got {len(pd_gains)}: {pd_gains!r}."
            )
        if not blend[0] < blend[1]:
            raise ValueError(f"blend must be an interval (c0, c1) of cos(theta) with c0 < c1; got {blend!r}.")
        self.energy_gain, self.cart_damping, self.position_gain, self.lead = (
            energy_gain,
            cart_damping,
            position_gain,
            lead,
        )
        self.pd_gains = tuple(float(k) for k in pd_gains)
        self.blend = (float(blend[0]), float(blend[1]))
        self.brake_speed, self.brake_position, self.brake_force = brake_speed, brake_position, brake_force
        self.offset, self.max_force = offset, max_force
        self.cart_mass, self.pole_mass, self.half_length, self.g = cart_mass, pole_mass, half_length, g
        self.inertia = 4.0 / 3.0 * pole_mass * half_length**2
        if action_dtype is not None and not (isinstance(action_dtype, torch.dtype) and action_dtype.is_floating_point):
            raise TypeError(f"action_dtype must be a floating torch.dtype or None; got {action_dtype!r}.")
        self.action_dtype = action_dtype
        self.in_keys = [observation_key]
        self.out_keys = [action_key]

    def energy(self, observation: torch.Tensor) -> torch.Tensor:
        """The pole's energy relative to upright at rest, shape ``[..., 1]`` (``-2 m l g`` hanging at rest)."""
        cos, theta_dot = observation[..., 2:3], observation[..., 4:5]
        return self.inertia * theta_dot**2 / 2 + self.pole_mass * self.half_length * self.g * (cos - 1)

    def force(self, observation: torch.Tensor) -> torch.Tensor:
        """The force for observations of shape ``[..., 5]`` (``forward`` without the tensordict), ``[..., 1]``."""
        x, x_dot = observation[..., 0:1], observation[..., 1:2]
        cos, sin, theta_dot = observation[..., 2:3], observation[..., 3:4], observation[..., 4:5]
        theta = torch.atan2(sin, cos)
        m, ml = self.pole_mass, self.pole_mass * self.half_length
        accel = self.energy_gain * (self.energy(observation) * cos * theta_dot - self.cart_damping * x_dot)
        accel = accel - self.position_gain * (x - self.lead * sin)
        u_energy = (
            (self.cart_mass + m) * accel - ml * sin * theta_dot**2 + cos * ml * (self.g * sin - accel) / self.inertia
        )
        k_theta, k_x, k_theta_dot, k_x_dot = self.pd_gains
        u_pd = k_theta * theta + k_x * x + k_theta_dot * theta_dot + k_x_dot * x_dot
        s = ((cos - self.blend[0]) / (self.blend[1] - self.blend[0])).clamp(0.0, 1.0)
        w = s * s * (3 - 2 * s)
        u = (1 - w) * u_energy + w * u_pd
        brake = (x_dot.abs() > self.brake_speed) & (x.abs() > self.brake_position)
        u = torch.where(brake, -self.brake_force * torch.sign(x_dot), u)
        if self.action_dtype is not None:
            u = u.to(self.action_dtype)
        return (u + self.offset).clamp(-self.max_force, self.max_force)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        tensordict.set(self.out_keys[0], self.force(tensordict.get(self.in_keys[0])))
        return tensordict
