"""The MuJoCo simulator state of a Gymnasium env, written to the tensordict every step."""

from __future__ import annotations

from typing import Any

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Composite, Unbounded
from torchrl.envs import Transform

from torchrl_multicalf.mujoco_state import SIMULATOR_STATE_KEY, mujoco_env, read_state, state_spec

__all__ = ["SIMULATOR_STATE_KEY", "SimulatorState", "mujoco_env", "read_state", "state_spec"]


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
