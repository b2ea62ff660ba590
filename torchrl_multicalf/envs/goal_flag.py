"""An env transform that flags the states inside a goal set, for the goal lock of the Multi-CALF rule."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Binary, Composite
from torchrl.envs import Transform

__all__ = ["GoalFlag", "in_goal_box"]


def in_goal_box(
    observation: torch.Tensor, center: Sequence[float] | torch.Tensor, half_widths: Sequence[float] | torch.Tensor
) -> torch.Tensor:
    r"""Whether each observation lies strictly inside a box: :math:`|o_i - c_i| < h_i` for every coordinate.

    Compared in float64 (a float32 observation converts exactly), ``[*batch, 1]`` bool.

    Args:
        observation (torch.Tensor): ``[*batch, obs_dim]``.
        center (sequence of float or torch.Tensor): the box's centre, ``obs_dim`` values (a float64 tensor on the
            observation's device is used as it is).
        half_widths (sequence of float or torch.Tensor): its half-widths, ``obs_dim`` values.

    Examples:
        >>> obs = torch.tensor([[1.0, 0.0, 0.29], [1.0, 0.0, 0.31]])   # the Pendulum goal box: |omega| < 0.3
        >>> in_goal_box(obs, (1.0, 0.0, 0.0), (0.05, 0.05, 0.3)).flatten().tolist()
        [True, False]
    """
    c = torch.as_tensor(center, dtype=torch.float64, device=observation.device)
    h = torch.as_tensor(half_widths, dtype=torch.float64, device=observation.device)
    if c.dim() != 1 or c.shape != h.shape:
        raise ValueError(
            f"center and half_widths must be two sequences of one length; got {len(c)} and {len(h)} values."
        )
    if observation.shape[-1:] != c.shape:
        raise ValueError(
            f"the goal box has {c.numel()} coordinates, but the observation has shape {tuple(observation.shape)}."
        )
    return ((observation.to(torch.float64) - c).abs() < h).all(dim=-1, keepdim=True)


class GoalFlag(Transform):
    r"""Writes whether the current observation is inside a goal set: the ``in_goal`` flag of the goal lock.

    On reset and after every step it writes ``out_key`` (bool ``[*batch, 1]``), so that a policy reading it at
    the root sees the flag of the state it acts in: ``MultiCALFModule(..., goal_key="in_goal")`` (or
    :class:`~torchrl_multicalf.MultiCALFTransform`) hands every step inside the goal set to the alternative and
    updates no best-seen value there, the CALF wrapper's goal lock as published. The set is a box (``box=``:
    :func:`in_goal_box`, strictly inside) or any callable ``in_goal(observation) -> bool [*batch, 1]`` tensor.

    Args:
        in_goal (callable, optional): ``[*batch, obs_dim]`` observation to a bool ``[*batch, 1]`` (or ``[*batch]``)
            flag. Defaults to ``None``: give ``box``.

    Keyword Args:
        box (tuple, optional): ``(center, half_widths)``, two sequences of floats: a box on the observation.
            Defaults to ``None``: give ``in_goal``.
        in_key (NestedKey): the observation. Defaults to ``"observation"``.
        out_key (NestedKey): the flag. Defaults to ``"in_goal"``.

    Examples:
        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_multicalf.envs import make_gym_env
        >>> env = make_gym_env("Pendulum-v1", seed=0)   # [cos, sin, omega]: upright and slow is the goal box
        >>> env.append_transform(GoalFlag(box=((1.0, 0.0, 0.0), (0.05, 0.05, 0.3))))
        TransformedEnv(...)
        >>> env.reset()["in_goal"].tolist()
        [False]
        >>> near = GoalFlag(lambda obs: obs[..., :1] > 0.9)   # any callable on the observation
        >>> near.in_goal(torch.tensor([[0.95, 0.3, 0.0]])).tolist()
        [[True]]
    """

    def __init__(
        self,
        in_goal: Callable[[torch.Tensor], torch.Tensor] | None = None,
        *,
        box: tuple[Sequence[float], Sequence[float]] | None = None,
        in_key: NestedKey = "observation",
        out_key: NestedKey = "in_goal",
    ) -> None:
        if (in_goal is None) == (box is None):
            raise ValueError("GoalFlag needs exactly one goal set: a callable in_goal or box=(center, half_widths).")
        if in_goal is not None and not callable(in_goal):
            raise TypeError(f"in_goal must be a callable on the observation; got {type(in_goal).__name__}.")
        if box is not None:
            if not isinstance(box, (tuple, list)) or len(box) != 2:
                raise ValueError(f"box must be (center, half_widths); got {box!r}.")
            in_goal_box(torch.zeros(len(box[0])), box[0], box[1])  # checks the lengths now, not at the first step
        super().__init__(in_keys=[in_key], out_keys=[out_key])
        self._in_goal = in_goal
        self.box = None if box is None else (tuple(float(c) for c in box[0]), tuple(float(h) for h in box[1]))
        # the box as float64 tensors once, not at every step (moved with the observation's device when it differs)
        self._box = None if self.box is None else tuple(torch.tensor(side, dtype=torch.float64) for side in self.box)

    def in_goal(self, observation: torch.Tensor) -> torch.Tensor:
        """The flag of each observation, bool ``[*batch, 1]`` (``ValueError`` if the callable gives another shape)."""
        if self._box is not None:
            if self._box[0].device != observation.device:
                self._box = tuple(side.to(observation.device) for side in self._box)
            return in_goal_box(observation, *self._box)
        assert self._in_goal is not None
        flag = torch.as_tensor(self._in_goal(observation), device=observation.device)
        batch = observation.shape[:-1]
        if flag.shape == batch:
            flag = flag.unsqueeze(-1)
        if flag.shape != (*batch, 1):
            raise ValueError(
                f"GoalFlag: in_goal gave a flag of shape {list(flag.shape)} for observations of shape "
                f"{list(observation.shape)}; expected [*batch, 1] or [*batch]."
            )
        return flag.to(torch.bool)

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        next_tensordict.set(self.out_keys[0], self.in_goal(next_tensordict.get(self.in_keys[0])))
        return next_tensordict

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        return self._call(tensordict_reset)

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = Binary(
            n=1, shape=(*observation_spec.shape, 1), dtype=torch.bool, device=observation_spec.device
        )
        return observation_spec

    def __repr__(self) -> str:
        goal = f"box={self.box}" if self.box is not None else f"in_goal={self._in_goal!r}"
        return f"{type(self).__name__}({goal}, in_key={self.in_keys[0]!r}, out_key={self.out_keys[0]!r})"
