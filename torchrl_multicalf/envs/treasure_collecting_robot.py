"""The treasure-collecting robot of the CALF line's control tasks, as a Gymnasium env."""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

__all__ = ["TreasureCollectingRobotEnv", "wrap_angle"]

SPEED = 0.15  # the robot's constant speed (passes through float32 before it moves the float64 position)
DT = 0.05
MAX_TURN = math.pi
GOAL = (0.0, 0.5)
GOAL_RADIUS = 0.05
TARGET_RADIUS = 0.05
TARGET_SPEED = 0.12
TARGET_NOISE = 0.25  # the target's per-step velocity noise, as a fraction of its (float32) speed
CAPTURE_RADIUS = 0.08
CAPTURE_REWARD = 50.0
PLACEMENT_GAP = 0.005  # a target is redrawn while within its radius plus this of the robot
PLACEMENT_TRIES = (5, 5, 40)  # layouts x rounds x draws before the last-resort uniform draw


def wrap_angle(angle: float) -> float:
    r"""``angle`` wrapped into :math:`[-\pi, \pi)` (Python float arithmetic, as the env does it).

    Examples:
        >>> wrap_angle(math.pi), wrap_angle(-math.pi), round(wrap_angle(3 * math.pi / 2), 6)
        (-3.141592653589793, -3.141592653589793, -1.570796)
    """
    return float((angle + math.pi) % (2 * math.pi) - math.pi)


class TreasureCollectingRobotEnv(gym.Env[np.ndarray, np.ndarray]):
    r"""Drive a constant-speed unicycle to a goal, catching a wandering treasure on the way if it pays.

    The robot moves at speed 0.15 in the unit square and turns at the commanded rate
    :math:`\omega \in [-\pi, \pi]` (the action, float32, shape ``(1,)``); :math:`\Delta t = 0.05`. The
    goal is the disc of radius 0.05 around :math:`(0, 0.5)`: reaching it **terminates** the episode
    (registered as ``torchrl_multicalf/TreasureCollectingRobot-v0``, truncated after 1000 steps). A
    target of radius 0.05 random-walks at speed at most 0.12 (velocity noise of std :math:`0.25 \cdot 0.12`
    per step and component, reflection on the walls :math:`[r, 1 - r]`) until the robot comes within
    0.08 of it; then it is captured (its radius becomes 0 and it stops).

    A step, in this order: the target moves (while not captured); the robot moves with its **old**
    heading, :math:`p \leftarrow \mathrm{clip}(p + 0.15 \cdot 0.05 [\cos\theta, \sin\theta], 0, 1)`,
    then turns, :math:`\theta \leftarrow \mathrm{wrap}(\theta + 0.05\,\omega)`; the distance
    :math:`d = |p_{target} - p|` and heading error :math:`e = |\mathrm{wrap}(\angle(p_{target} - p) -
    \theta)|` are taken (both 0 after the capture); the goal is tested; the capture is tested. The reward
    is :math:`-d - 0.2\,e / \pi + 50\,[\text{captured at this step}]`, with :math:`d` and :math:`e` from
    before the capture; reaching the goal adds nothing, and after a capture the reward is 0.

    The observation (float32, 9) is
    ``[p_x, p_y, cos(theta), sin(theta), 0, 0.5, target_x, target_y, target_r]``. A reset draws from
    ``numpy.random.default_rng(seed)`` (Gymnasium's ``np_random``), in the published order: the start
    :math:`p = (U(0.7, 0.9), U(0.1, 0.9))` (float32) heading :math:`\pi`; then per layout one
    ``choice(1, size=1, replace=False)`` and up to 5 x 40 target draws :math:`(U(0.15, 0.85),
    U(0.05, 0.95))` until one lies inside the square and farther than :math:`r + 0.005` from the robot;
    the target's velocity angle :math:`U(0, 2\pi)`; the same generator then draws the per-step noise.
    Positions, speeds and headings keep the published NumPy dtypes (NumPy 2's promotion), which the
    published returns need bit for bit.

    Keyword Args:
        render_mode (None): no rendering. Defaults to ``None``.

    Examples:
        >>> import gymnasium as gym
        >>> import torchrl_multicalf.envs  # registers the id
        >>> env = gym.make("torchrl_multicalf/TreasureCollectingRobot-v0")
        >>> obs, _ = env.reset(seed=20260801)
        >>> obs.dtype, obs.shape, env.spec.max_episode_steps
        (dtype('float32'), (9,), 1000)
        >>> obs, reward, terminated, truncated, info = env.step(np.array([0.0], dtype=np.float32))
        >>> round(reward, 4), terminated, truncated, info
        (-0.6352, False, False, {'captured': False})
    """

    metadata: dict[str, Any] = {"render_modes": [], "render_fps": round(1 / DT)}

    def __init__(self, *, render_mode: None = None) -> None:
        if render_mode is not None:
            raise ValueError(
                f"TreasureCollectingRobotEnv does not render; render_mode must be None; got {render_mode!r}."
            )
        self.render_mode = render_mode
        self.action_space = spaces.Box(-MAX_TURN, MAX_TURN, shape=(1,), dtype=np.float32)
        low = np.array([0, 0, -1, -1, 0, 0, 0, 0, 0], dtype=np.float32)
        self.observation_space = spaces.Box(low, np.ones(9, dtype=np.float32), dtype=np.float32)
        self._goal = np.array(GOAL, dtype=np.float32)
        # float32 throughout, as published: the target [x, y, r], its velocity and its speed
        self._target = np.zeros(3, dtype=np.float32)
        self._target_velocity = np.zeros(2, dtype=np.float32)
        self._target_speed = np.float32(TARGET_SPEED)
        self._position: np.ndarray = np.zeros(2, dtype=np.float32)
        self._heading = math.pi

    @staticmethod
    def in_goal(observation: np.ndarray) -> np.ndarray:
        """The published goal set on observations ``[..., 9]``: the robot within 0.05 of ``(0, 0.5)``.

        Examples:
            >>> obs = np.zeros((2, 9), dtype=np.float32); obs[:, 1] = [0.5, 0.4]
            >>> TreasureCollectingRobotEnv.in_goal(obs).tolist()
            [True, False]
        """
        position = np.asarray(observation)[..., 0:2].astype(np.float64)
        return np.linalg.norm(position - np.asarray(GOAL), axis=-1) <= GOAL_RADIUS

    @property
    def captured(self) -> bool:
        """Whether the target has been captured in this episode."""
        return bool(self._target[2] <= 0)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        """Draw a start state and a target; ``seed`` reseeds ``np_random`` first (Gymnasium's convention).

        Keyword Args:
            seed (int, optional): the seed. Defaults to ``None`` (continue the current stream).
            options (dict, optional): unused. Defaults to ``None``.

        Returns:
            The float32 observation and an info dict with ``"captured"`` (``False``).
        """
        super().reset(seed=seed)
        rng = self.np_random
        self._position = np.array([rng.uniform(0.7, 0.9), rng.uniform(0.1, 0.9)], dtype=np.float32)
        self._heading = math.pi
        self._place_target(rng)
        angle = float(rng.uniform(0.0, 2 * math.pi))
        self._target_velocity = self._heading_vector(angle) * float(self._target_speed)
        return self._observation(), {"captured": False}

    def _place_target(self, rng: np.random.Generator) -> None:
        layouts, rounds, draws = PLACEMENT_TRIES
        r = TARGET_RADIUS
        for _ in range(layouts):
            rng.choice(1, size=1, replace=False)
            for _ in range(rounds * draws):
                candidate = np.array(
                    [float(rng.uniform(0.1 + r, 0.9 - r)), float(rng.uniform(r, 1.0 - r)), r], dtype=np.float32
                )
                center, radius = candidate[:2], float(candidate[2])
                inside = np.all(center - radius >= 0.0) and np.all(center + radius <= 1.0)
                if inside and np.linalg.norm(center - self._position) >= radius + PLACEMENT_GAP:
                    self._target = candidate
                    return
        self._target = np.array([*rng.uniform(r, 1.0 - r, size=2), r], dtype=np.float32)

    @staticmethod
    def _heading_vector(angle: float) -> np.ndarray:
        return np.array([math.cos(angle), math.sin(angle)], dtype=np.float32)

    def _observation(self) -> np.ndarray:
        observation = np.zeros(9, dtype=np.float32)
        observation[0:2] = self._position
        observation[2:4] = math.cos(self._heading), math.sin(self._heading)
        observation[4:6] = self._goal
        observation[6:9] = self._target
        return observation

    def _move_target(self) -> None:
        radius, speed = self._target[2], self._target_speed
        velocity = self._target_velocity + self.np_random.normal(0.0, TARGET_NOISE * speed, size=2).astype(np.float32)
        norm = float(np.linalg.norm(velocity))
        if norm > speed:
            velocity = velocity / norm * speed
        position = self._target[0:2] + velocity * DT
        for axis in range(2):
            if position[axis] < radius:
                position[axis], velocity[axis] = radius, -velocity[axis]
            elif position[axis] > 1.0 - radius:
                position[axis], velocity[axis] = 1.0 - radius, -velocity[axis]
        self._target[0:2] = position
        self._target_velocity = velocity

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        r"""Move for 0.05 s at the commanded turn rate.

        Args:
            action (np.ndarray): the turn rate, shape ``(1,)`` (cast to float32, clipped to :math:`\pm\pi`).

        Returns:
            The observation, the reward, ``terminated`` (the goal is reached), ``truncated`` (``False``: the
            horizon is the ``TimeLimit`` of the registered id) and an info dict with ``"captured"``.
        """
        turn = np.asarray(action, dtype=np.float32).reshape(-1)
        if turn.shape != (1,):
            raise ValueError(f"the action must hold one turn rate; got shape {np.shape(action)}.")
        # as published: the clip in float32 (to float32 pi, just above pi), then in float64 to pi; the speed passes
        # through the same float32 action vector, and its float64 step length makes the position float64
        omega = np.clip(float(np.clip(turn[0], -MAX_TURN, MAX_TURN)), -MAX_TURN, MAX_TURN)
        speed = np.clip(float(np.float32(SPEED)), 0.0, SPEED)
        if not self.captured:
            self._move_target()
        self._position = np.clip(self._position + self._heading_vector(self._heading) * (speed * DT), 0.0, 1.0)
        self._heading = wrap_angle(self._heading + omega * DT)
        distance = error = 0.0
        if not self.captured:
            offset = self._target[:2] - self._position
            distance = float(np.linalg.norm(offset))
            if float(np.dot(offset, offset)) >= 1e-12:
                error = abs(wrap_angle(math.atan2(float(offset[1]), float(offset[0])) - self._heading))
        terminated = float(np.linalg.norm(self._goal - self._position)) <= GOAL_RADIUS
        caught = False
        if not self.captured and np.linalg.norm(self._position - self._target[:2]) <= max(
            float(self._target[2]), CAPTURE_RADIUS
        ):
            self._target[2] = 0.0
            self._target_velocity = np.zeros(2, dtype=np.float32)
            caught = True
        reward = -distance - 0.2 * (error / math.pi) + (CAPTURE_REWARD if caught else 0.0)
        return self._observation(), reward, terminated, False, {"captured": self.captured}
