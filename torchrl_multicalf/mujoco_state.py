"""MuJoCo's integration state: the key it is kept under, its spec, and reading it from a Gymnasium ``MujocoEnv``.

Shared by the transform that writes it each step (:class:`~torchrl_multicalf.envs.SimulatorState`) and the critic
that simulates from it (:class:`~torchrl_multicalf.modules.simulator_critic.SimulatorCritic`).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["SIMULATOR_STATE_KEY", "mujoco_env", "read_state", "state_spec"]

#: The entry :class:`~torchrl_multicalf.envs.SimulatorState` writes and
#: :class:`~torchrl_multicalf.modules.simulator_critic.SimulatorCritic` reads by default.
SIMULATOR_STATE_KEY = "simulator_state"


def state_spec() -> Any:
    """MuJoCo's ``mjSTATE_INTEGRATION``: everything ``mj_step`` reads (time, ``qpos``, ``qvel``, ``act``, the solver's
    warm start, ``ctrl`` and the applied forces), so that stepping from a restored state is bit-for-bit the original.

    Examples:
        >>> int(state_spec()) > 0
        True
    """
    import mujoco

    return mujoco.mjtState.mjSTATE_INTEGRATION


def mujoco_env(env: Any) -> Any:
    """The Gymnasium ``MujocoEnv`` inside ``env`` (a Gymnasium env, or TorchRL's ``GymEnv``/``GymWrapper`` of one,
    transformed or not); ``TypeError`` when there is none.

    Examples:
        >>> from torchrl.envs import GymEnv
        >>> type(mujoco_env(GymEnv("Hopper-v5"))).__name__
        'HopperEnv'
    """
    candidate = env
    base = getattr(env, "base_env", None)  # a TransformedEnv
    if base is not None:
        candidate = base
    inner = candidate.__dict__.get("_env", candidate)  # TorchRL's GymWrapper keeps the Gymnasium env in ``_env``
    unwrapped = getattr(inner, "unwrapped", inner)
    if not (hasattr(unwrapped, "model") and hasattr(unwrapped, "data") and hasattr(unwrapped, "frame_skip")):
        raise TypeError(
            f"expected a Gymnasium MuJoCo env (a gymnasium.envs.mujoco.MujocoEnv, e.g. Hopper-v5, or TorchRL's GymEnv "
            f"of one); got {type(unwrapped).__name__}, which has no MuJoCo model and data."
        )
    return unwrapped


def read_state(env: Any) -> np.ndarray:
    """The ``mjSTATE_INTEGRATION`` vector (float64) of a Gymnasium ``MujocoEnv`` (see :func:`state_spec`).

    Examples:
        >>> import gymnasium as gym
        >>> hopper = gym.make("Hopper-v5").unwrapped
        >>> _ = hopper.reset(seed=0)
        >>> read_state(hopper).shape
        (58,)
    """
    import mujoco

    spec = state_spec()
    state = np.empty(mujoco.mj_stateSize(env.model, spec), dtype=np.float64)
    mujoco.mj_getState(env.model, env.data, state, spec)
    return state
