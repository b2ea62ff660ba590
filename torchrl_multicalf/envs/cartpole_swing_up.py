"""The cart-pole swing-up of the CALF line's control tasks, as a Gymnasium env."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = [
    "CartPoleSwingUpEnv",
    "cartpole_swing_up_observation",
    "cartpole_swing_up_reward",
    "cartpole_swing_up_step",
]

GRAVITY = 9.8
CART_MASS = 1.0
POLE_MASS = 0.1
HALF_LENGTH = 0.5
DT = 0.02
MAX_FORCE = 10.0
X_LIMIT = 7.5  # the track: x is clipped here, and an outward x_dot is zeroed
X_DOT_LIMIT = 12.0
THETA_DOT_LIMIT = 15.0
X_COST_LIMIT = 5.0  # the reward's position term saturates here
# float32, as published: the start state adds float64 uniform draws to float32 [0, 0, pi, 0] between float32 bounds
# (float32 pi is 8.7e-8 above pi; the chaotic trials' returns show the difference)
RESET_CENTER = np.array([0.0, 0.0, math.pi, 0.0], dtype=np.float32)
RESET_HALF_WIDTH = np.array([1.0, 1.0, math.pi, 1.0], dtype=np.float32)


def cartpole_swing_up_step(state: np.ndarray, force: np.ndarray | float) -> np.ndarray:
    r"""One explicit-Euler step of the saturated cart-pole, for states of shape ``[..., 4]``.

    With :math:`F = \mathrm{clip}(f, -10, 10)`, :math:`M = 1`, :math:`m = 0.1`, half-length
    :math:`l = 0.5`, :math:`g = 9.8` and :math:`\theta = 0` upright:

    .. math::

        \tau = \frac{F + m l \dot\theta^2 \sin\theta}{M + m}, \quad
        \ddot\theta = \frac{g \sin\theta - \cos\theta\,\tau}{l\,(4/3 - m \cos^2\theta / (M + m))}, \quad
        \ddot x = \tau - \frac{m l \ddot\theta \cos\theta}{M + m}

    and ``x, x_dot, theta, theta_dot`` each advance by ``0.02`` times the old rate. Then ``x`` is
    clipped to :math:`\pm 7.5` (an ``x_dot`` that points further out of the track is set to 0),
    ``x_dot`` to :math:`\pm 12` and ``theta_dot`` to :math:`\pm 15`. ``theta`` is not wrapped. The
    arithmetic is elementwise NumPy in the state's dtype (float64 in the env), so a batch of states
    steps exactly as each of them would alone.

    Args:
        state (np.ndarray): ``[..., 4]`` states ``[x, x_dot, theta, theta_dot]``.
        force (np.ndarray or float): ``[...]`` forces (clipped to :math:`\pm 10`).

    Returns:
        The next states, same shape and dtype as ``state``.

    Examples:
        >>> s = cartpole_swing_up_step(np.array([0.0, 1.0, 0.0, 0.0]), 11.0)   # upright, moving right, pushed
        >>> s.tolist()   # x += 0.02 * 1; x_dot += 0.02 * x_acc(F = 10); theta_dot += 0.02 * theta_acc
        [0.02, 1.1951219512195121, 0.0, -0.2926829268292683]
    """
    x, x_dot, theta, theta_dot = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    f = np.clip(np.asarray(force), -MAX_FORCE, MAX_FORCE).astype(state.dtype)
    total_mass = CART_MASS + POLE_MASS
    sin, cos = np.sin(theta), np.cos(theta)
    temp = (f + POLE_MASS * HALF_LENGTH * theta_dot**2 * sin) / total_mass
    theta_acc = (GRAVITY * sin - cos * temp) / (HALF_LENGTH * (4.0 / 3.0 - POLE_MASS * cos**2 / total_mass))
    x_acc = temp - POLE_MASS * HALF_LENGTH * theta_acc * cos / total_mass
    new_x = x + DT * x_dot
    new_x_dot = x_dot + DT * x_acc
    new_theta = theta + DT * theta_dot
    new_theta_dot = theta_dot + DT * theta_acc
    outward = ((new_x > X_LIMIT) & (new_x_dot > 0)) | ((new_x < -X_LIMIT) & (new_x_dot < 0))
    new_x = np.clip(new_x, -X_LIMIT, X_LIMIT)
    new_x_dot = np.clip(np.where(outward, 0.0, new_x_dot), -X_DOT_LIMIT, X_DOT_LIMIT)
    new_theta_dot = np.clip(new_theta_dot, -THETA_DOT_LIMIT, THETA_DOT_LIMIT)
    return np.stack([new_x, new_x_dot, new_theta, new_theta_dot], axis=-1).astype(state.dtype, copy=False)


def cartpole_swing_up_reward(state: np.ndarray) -> np.ndarray:
    r"""The reward of a state: :math:`-\tfrac12 \mathrm{wrap}(\theta)^2 - \tfrac12 \mathrm{clip}(x, \pm 5)^2
    - 0.05\,\dot\theta^2 - 0.05\,\dot x^2`, with :math:`\mathrm{wrap}(\theta) \in [-\pi, \pi)`.

    Args:
        state (np.ndarray): ``[..., 4]`` states ``[x, x_dot, theta, theta_dot]``.

    Returns:
        ``[...]`` rewards (0 upright at rest at the centre).

    Examples:
        >>> states = np.array([[1.0, 2.0, 2 * np.pi + 1.0, 1.0], [6.0, 1.0, 0.0, 2.0]])   # x cost saturates at 5
        >>> cartpole_swing_up_reward(states).round(9).tolist()
        [-1.25, -12.75]
    """
    x, x_dot, theta, theta_dot = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    wrapped = np.mod(theta + np.pi, 2.0 * np.pi) - np.pi
    x_cost = np.clip(x, -X_COST_LIMIT, X_COST_LIMIT)
    return -0.5 * wrapped**2 - 0.5 * x_cost**2 - 0.05 * theta_dot**2 - 0.05 * x_dot**2


def cartpole_swing_up_observation(state: np.ndarray) -> np.ndarray:
    """``[x, x_dot, cos(theta), sin(theta), theta_dot]`` as float32, shape ``[..., 5]``.

    Examples:
        >>> cartpole_swing_up_observation(np.array([1.0, 2.0, np.pi, 3.0])).round(6).tolist()
        [1.0, 2.0, -1.0, 0.0, 3.0]
    """
    x, x_dot, theta, theta_dot = state[..., 0], state[..., 1], state[..., 2], state[..., 3]
    return np.stack([x, x_dot, np.cos(theta), np.sin(theta), theta_dot], axis=-1).astype(np.float32)


class CartPoleSwingUpEnv(gym.Env[np.ndarray, np.ndarray]):
    r"""Swing a pole up from hanging and balance it on a cart: the CALF line's cart-pole task.

    The state ``[x, x_dot, theta, theta_dot]`` (float64, :math:`\theta = 0` upright) follows
    :func:`cartpole_swing_up_step`; the reward is :func:`cartpole_swing_up_reward` of the state
    reached; the observation is :func:`cartpole_swing_up_observation` (float32). The action is a
    force in :math:`[-10, 10]`. The episode never terminates; registered as
    ``torchrl_multicalf/CartPoleSwingUp-v0`` it is truncated after 1000 steps (20 s). A reset draws
    :math:`[0, 0, \pi, 0] + U(-[1, 1, \pi, 1], [1, 1, \pi, 1])` from the env's ``np_random``: any
    angle, near the centre, slowly moving (the centre and the bounds are float32, :math:`\pi` included, and the
    draw float64, as published). The force is applied in float64: a float64 action keeps its precision.

    Keyword Args:
        render_mode (None): no rendering. Defaults to ``None``.

    Examples:
        >>> import gymnasium as gym
        >>> import torchrl_multicalf.envs  # registers the id
        >>> env = gym.make("torchrl_multicalf/CartPoleSwingUp-v0")
        >>> obs, _ = env.reset(seed=0)
        >>> obs.dtype, obs.shape, env.spec.max_episode_steps
        (dtype('float32'), (5,), 1000)
        >>> obs, reward, terminated, truncated, _ = env.step(np.array([10.0], dtype=np.float32))
        >>> reward == cartpole_swing_up_reward(env.unwrapped.state), terminated, truncated
        (np.True_, False, False)
    """

    metadata: dict[str, Any] = {"render_modes": [], "render_fps": round(1 / DT)}

    def __init__(self, *, render_mode: None = None) -> None:
        if render_mode is not None:
            raise ValueError(f"CartPoleSwingUpEnv does not render; render_mode must be None; got {render_mode!r}.")
        self.render_mode = render_mode
        self.action_space = spaces.Box(-MAX_FORCE, MAX_FORCE, shape=(1,), dtype=np.float32)
        high = np.array([X_LIMIT, X_DOT_LIMIT, 1.0, 1.0, THETA_DOT_LIMIT], dtype=np.float32)
        self.observation_space = spaces.Box(-high, high, dtype=np.float32)
        self.state = np.zeros(4)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Draw a start state; ``seed`` reseeds ``np_random`` first (Gymnasium's convention).

        Keyword Args:
            seed (int, optional): the seed. Defaults to ``None`` (continue the current stream).
            options (dict, optional): unused. Defaults to ``None``.

        Returns:
            The float32 observation and an empty info dict.
        """
        super().reset(seed=seed)
        self.state = RESET_CENTER + self.np_random.uniform(-RESET_HALF_WIDTH, RESET_HALF_WIDTH)
        return cartpole_swing_up_observation(self.state), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        r"""Apply one force for 0.02 s.

        Args:
            action (np.ndarray): the force, shape ``(1,)`` (clipped to :math:`\pm 10`).

        Returns:
            The observation, the reward of the state reached, ``terminated`` (always ``False``),
            ``truncated`` (``False``: the horizon is the ``TimeLimit`` of the registered id) and an empty info dict.
        """
        force = np.asarray(action, dtype=np.float64).reshape(-1)  # a float32 force converts exactly
        if force.shape != (1,):
            raise ValueError(f"the action must hold one force; got shape {np.shape(action)}.")
        self.state = cartpole_swing_up_step(self.state, force[0])
        reward = float(cartpole_swing_up_reward(self.state))
        return cartpole_swing_up_observation(self.state), reward, False, False, {}
