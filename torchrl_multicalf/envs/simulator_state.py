"""The MuJoCo simulator state of a Gymnasium env, written to the tensordict every step."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

__all__ = ["SIMULATOR_STATE_KEY", "SimulatorState", "mujoco_env", "read_state", "state_spec"]

#: The entry :class:`SimulatorState` writes and :class:`~torchrl_multicalf.modules.simulator_critic.SimulatorCritic`
#: reads by default.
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


class SimulatorState(Transform):
    """Writes the MuJoCo state of a Gymnasium env to ``state_key`` at reset and after every step.

    The entry is MuJoCo's ``mjSTATE_INTEGRATION`` vector (``mj_getState``), float64 with shape
    ``[mj_stateSize]`` (58 for Hopper-v5: time, 6 ``qpos``, 6 ``qvel``, 6 warm-start accelerations, 3
    ``ctrl``, 6 + 30 applied forces). It holds everything ``mj_step`` reads, so a copy of the simulator
    restored from it with ``mj_setState`` steps exactly as the env does (``qpos``/``qvel`` alone would
    miss the constraint solver's warm start, and drift by solver tolerance). It is what
    :class:`~torchrl_multicalf.modules.simulator_critic.SimulatorCritic` reads.

    It must sit directly on one Gymnasium MuJoCo env (``TransformedEnv(GymEnv("Hopper-v5"), SimulatorState())``),
    inside each sub-env of a batched env, so that it also works in a
    :class:`~torchrl.envs.ParallelEnv`'s workers: ``make_gym_env(..., simulator_state=True)`` builds that. An outer
    :class:`~torchrl.envs.DoubleToFloat` without ``in_keys`` would cast the entry to float32 and lose exactness:
    ``make_gym_env`` lists the keys it casts.

    Keyword Args:
        state_key (NestedKey): the entry written. Defaults to ``"simulator_state"``.

    Examples:
        >>> from torchrl.envs import GymEnv, TransformedEnv
        >>> env = TransformedEnv(GymEnv("Hopper-v5"), SimulatorState())
        >>> td = env.reset(seed=0)
        >>> td["simulator_state"].shape, td["simulator_state"].dtype
        (torch.Size([58]), torch.float64)
        >>> qpos = td["simulator_state"][1:7]   # after the time
        >>> bool((qpos.numpy() == mujoco_env(env).data.qpos).all())
        True
    """

    def __init__(self, *, state_key: NestedKey = SIMULATOR_STATE_KEY) -> None:
        super().__init__(in_keys=[], out_keys=[state_key])
        self.state_key = state_key

    def _simulator(self) -> Any:
        parent = self.parent
        if parent is None:
            raise RuntimeError(
                "SimulatorState reads the MuJoCo state of the env it transforms, and has no parent env: use it inside "
                "TransformedEnv(GymEnv(...), SimulatorState()), or make_gym_env(..., simulator_state=True)."
            )
        return mujoco_env(parent)

    def _state(self) -> torch.Tensor:
        return torch.from_numpy(read_state(self._simulator()))

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        tensordict_reset.set(self.state_key, self._state())
        return tensordict_reset

    def _step(self, tensordict: TensorDictBase, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.state_key, self._state())
        return next_tensordict

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        return next_tensordict

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        import mujoco

        size = mujoco.mj_stateSize(self._simulator().model, state_spec())
        observation_spec[self.state_key] = Unbounded(
            shape=(*observation_spec.shape, size), dtype=torch.float64, device=observation_spec.device
        )
        return observation_spec
