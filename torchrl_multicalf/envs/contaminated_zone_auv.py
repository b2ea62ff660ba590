"""The contaminated-zone AUV of the CALF line's control tasks, as a Gymnasium env."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["ContaminatedZoneAUVEnv", "auv_in_zone"]

DT = 0.02
MASS = 1.0
INERTIA = 0.1
DRAG = 0.05  # C_d of the quadratic drag -C_d |v| v
LEVER = 0.2  # the lateral thruster's lever arm: torque = LEVER * F_lat
NET_DOWN = 0.5  # net downward force (weight minus buoyancy)
TOP = 4.0  # the surface; the hole is |x| <= HOLE_HALF_WIDTH on it
HOLE_HALF_WIDTH = 0.4
WALL = 2.5  # the side walls at |x| = WALL
X_CLIP = 2.51
Y_CLIP = (-0.01, 4.01)
MAX_LONG, MAX_LAT = 1.0, 0.5
MIN_SPEED = 1e-6  # below it the drag is zero


def auv_in_zone(x: np.ndarray | float, y: np.ndarray | float) -> np.ndarray:
    r"""Whether ``(x, y)`` lies in the contaminated zone :math:`x / 0.81 + (y - 2)^2 / 0.36 \le 1`.

    As published, the first term is :math:`x`, not :math:`x^2`: the zone is the region left of the
    parabola :math:`x = 0.81 - 2.25 (y - 2)^2`, unbounded toward :math:`-x` (not an ellipse).

    Examples:
        >>> auv_in_zone(np.array([0.0, 0.9, -2.0, 0.0]), np.array([2.0, 2.0, 2.0, 3.0])).tolist()
        [True, False, True, False]
    """
    return np.asarray(x / 0.81 + (y - 2.0) ** 2 / 0.36 <= 1.0)


class ContaminatedZoneAUVEnv(gym.Env[np.ndarray, np.ndarray]):
    r"""Steer an underwater vehicle up through a hole in the surface, around a contaminated zone.

    A planar rigid body with a longitudinal and a lateral thruster in a tank :math:`|x| \le 2.5`,
    :math:`0 \le y \le 4`; the exit is the hole :math:`|x| \le 0.4` at the top :math:`y = 4`, where the
    vehicle freezes. The state is :math:`(x, y, \theta, v_x, v_y, \omega)`; the observation is
    ``[x, y, cos(theta), sin(theta), v_x, v_y, omega]`` (float32); the action is
    :math:`(F_{long}, F_{lat}) \in [-1, 1] \times [-0.5, 0.5]` (float32, clipped again in the step).

    A step (semi-implicit Euler, :math:`\Delta t = 0.02`): a frozen vehicle does not move; one already
    in the hole freezes (its velocities become 0). Otherwise the thrust :math:`R(\theta) [F_{long},
    F_{lat}]`, the drag :math:`-0.05 |v| v` (0 for :math:`|v| \le 10^{-6}`) and the net downward force
    0.5 accelerate the unit mass, the torque :math:`0.2 F_{lat}` the inertia 0.1; velocities update
    first, then positions; :math:`x` is clipped to :math:`\pm 2.51` and :math:`y` to
    :math:`[-0.01, 4.01]`; in the hole the vehicle freezes, else a velocity component pointing out of
    a wall becomes 0. The reward of the state reached is

    .. math::

        r = -\tfrac14 (y - 4)^2 - \tfrac14 x^2 - 0.05 v_x^2 - 0.05 v_y^2 - 0.01 \omega^2
            - 5\,[x / 0.81 + (y - 2)^2 / 0.36 \le 1]

    (the zone test :func:`auv_in_zone` is published with :math:`x`, not :math:`x^2`), and it keeps
    accruing after the freeze. The episode never terminates; registered as
    ``torchrl_multicalf/ContaminatedZoneAUV-v0`` it is truncated after 1500 steps (30 s). The goal
    set is the hole, :meth:`in_goal`.

    A reset draws, from ``numpy.random.RandomState(seed)`` (the published generator, not Gymnasium's
    ``np_random``) in this order, :math:`x \sim U(-1.25, 1.25)`, :math:`y \sim U(0, 4/3)`,
    :math:`\theta \sim U(\pi/2 \pm \pi/20)` and :math:`v_x, v_y, \omega \sim U(-0.2, 0.2)`. The state is
    kept as NumPy scalars with the published dtypes (NumPy 2's promotion: after the first step
    :math:`\theta` and :math:`\omega` are float32, the rest float64), which the published returns need
    bit for bit.

    Keyword Args:
        render_mode (None): no rendering. Defaults to ``None``.

    Examples:
        >>> import gymnasium as gym
        >>> import torchrl_multicalf.envs  # registers the id
        >>> env = gym.make("torchrl_multicalf/ContaminatedZoneAUV-v0")
        >>> obs, _ = env.reset(seed=20260801)
        >>> obs.dtype, obs.shape, env.spec.max_episode_steps
        (dtype('float32'), (7,), 1500)
        >>> obs, reward, terminated, truncated, _ = env.step(np.array([1.0, 0.0], dtype=np.float32))
        >>> round(reward, 4), terminated, truncated
        (-4.0891, False, False)
    """

    metadata: dict[str, Any] = {"render_modes": [], "render_fps": round(1 / DT)}

    def __init__(self, *, render_mode: None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"ContaminatedZoneAUVEnv does not render; render_mode must be None; got {render_mode!r}.")
        self.render_mode = render_mode
        self.action_space = spaces.Box(
            np.array([-MAX_LONG, -MAX_LAT], dtype=np.float32), np.array([MAX_LONG, MAX_LAT], dtype=np.float32)
        )
        high = np.array([np.inf, np.inf, 1.0, 1.0, np.inf, np.inf, np.inf], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self._rng: np.random.RandomState | None = None
        # NumPy scalars or Python floats: their dtypes follow NumPy 2's promotion, as published
        self.x: Any = 0.0
        self.y: Any = 0.0
        self.theta: Any = 0.0
        self.v_x: Any = 0.0
        self.v_y: Any = 0.0
        self.omega: Any = 0.0
        self.frozen = False

    @staticmethod
    def in_goal(observation: np.ndarray) -> np.ndarray:
        r"""The published goal set on observations ``[..., 7]``: in the hole, :math:`y \ge 4` and :math:`|x| \le 0.4`.

        Examples:
            >>> obs = np.zeros((2, 7), dtype=np.float32); obs[:, 1] = 4.0; obs[1, 0] = 0.5
            >>> ContaminatedZoneAUVEnv.in_goal(obs).tolist()
            [True, False]
        """
        observation = np.asarray(observation)
        return (observation[..., 1] >= TOP) & (np.abs(observation[..., 0]) <= HOLE_HALF_WIDTH)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Draw a start state; ``seed`` starts a new ``RandomState`` (the published generator).

        Keyword Args:
            seed (int, optional): the seed. Defaults to ``None`` (continue the current stream; a first reset
                without a seed draws one from Gymnasium's ``np_random``).
            options (dict, optional): unused. Defaults to ``None``.

        Returns:
            The float32 observation and an empty info dict.
        """
        super().reset(seed=seed)
        if seed is not None:
            self._rng = np.random.RandomState(seed)
        elif self._rng is None:
            self._rng = np.random.RandomState(int(self.np_random.integers(2**32)))
        rng = self._rng
        # Python floats, drawn in the published order; NumPy's promotion rules then give the published dtypes
        self.x = rng.uniform(-1.25, 1.25)
        self.y = rng.uniform(0.0, 4.0 / 3.0)
        self.theta = rng.uniform(math.pi / 2 - math.pi / 20, math.pi / 2 + math.pi / 20)
        self.v_x = rng.uniform(-0.2, 0.2)
        self.v_y = rng.uniform(-0.2, 0.2)
        self.omega = rng.uniform(-0.2, 0.2)
        self.frozen = False
        return self._observation(), {}

    def _observation(self) -> np.ndarray:
        return np.array(
            [self.x, self.y, np.cos(self.theta), np.sin(self.theta), self.v_x, self.v_y, self.omega], dtype=np.float32
        )

    def _in_hole(self) -> bool:
        return bool(self.y >= TOP and abs(self.x) <= HOLE_HALF_WIDTH)

    def _freeze(self) -> None:
        self.frozen = True
        self.v_x = self.v_y = self.omega = 0.0

    def _move(self, force_long: np.float32, force_lat: np.float32) -> None:
        cos, sin = np.cos(self.theta), np.sin(self.theta)
        thrust_x = cos * force_long - sin * force_lat
        thrust_y = sin * force_long + cos * force_lat
        speed = np.sqrt(self.v_x**2 + self.v_y**2)
        drag_x, drag_y = (-DRAG * speed * self.v_x, -DRAG * speed * self.v_y) if speed > MIN_SPEED else (0.0, 0.0)
        alpha = LEVER * force_lat / INERTIA
        self.v_x = self.v_x + (thrust_x + drag_x) / MASS * DT
        self.v_y = self.v_y + (thrust_y + drag_y - NET_DOWN) / MASS * DT
        self.omega = self.omega + alpha * DT
        self.x = np.clip(self.x + self.v_x * DT, -X_CLIP, X_CLIP)
        self.y = np.clip(self.y + self.v_y * DT, *Y_CLIP)
        self.theta = self.theta + self.omega * DT
        if self._in_hole():
            self._freeze()
            return
        if (self.y < 0 and self.v_y < 0) or (self.y > TOP and self.v_y > 0):
            self.v_y = 0.0
        if (self.x < -WALL and self.v_x < 0) or (self.x > WALL and self.v_x > 0):
            self.v_x = 0.0

    def _reward(self) -> float:
        x, y = self.x, self.y
        cost = 0.25 * (y - TOP) ** 2 + 0.25 * x**2 + 0.05 * self.v_x**2 + 0.05 * self.v_y**2 + 0.01 * self.omega**2
        return float(np.float32(-cost - 5.0 * float(auv_in_zone(x, y))))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        """Apply the thrusts for 0.02 s.

        Args:
            action (np.ndarray): ``(F_long, F_lat)``, shape ``(2,)`` (cast to float32 and clipped).

        Returns:
            The observation, the float32 reward of the state reached, ``terminated`` (always ``False``),
            ``truncated`` (``False``: the horizon is the ``TimeLimit`` of the registered id) and an info dict with
            ``"frozen"`` (the vehicle has left through the hole).
        """
        force = np.asarray(action, dtype=np.float32).reshape(-1)
        if force.shape != (2,):
            raise ValueError(f"the action must hold two thrusts (F_long, F_lat); got shape {np.shape(action)}.")
        if not self.frozen:
            if self._in_hole():
                self._freeze()
            else:
                self._move(np.clip(force[0], -MAX_LONG, MAX_LONG), np.clip(force[1], -MAX_LAT, MAX_LAT))
        return self._observation(), self._reward(), False, False, {"frozen": self.frozen}
