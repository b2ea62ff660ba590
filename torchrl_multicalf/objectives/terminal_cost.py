"""An env transform that writes the binary terminal cost: 1 when an episode ends outside the goal set."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.utils import NestedKey
from torchrl.data import Bounded, Composite
from torchrl.envs import Transform

from torchrl_multicalf.envs.goal_flag import GoalFlag

__all__ = ["TerminalCost"]


class TerminalCost(Transform):
    r"""Writes the binary terminal cost of the constrained problem :math:`P(\text{end outside the goal}) \le \epsilon`.

    .. math::

        c_t = \mathbb{1}\big[d_t \land s_{t+1} \notin G\big], \qquad d_t = \text{terminated}_t \lor \text{truncated}_t

    so an episode's summed cost is 1 when it ends (by termination or truncation) outside the goal set :math:`G`
    and 0 otherwise, and its expectation is the probability the constraint bounds: the CALF wrapper's Lagrangian
    baselines as published. The goal set is :class:`~torchrl_multicalf.envs.GoalFlag`'s test, a box (``box=``,
    strictly inside) or a callable ``in_goal(observation) -> bool [*batch, 1]``.

    The cost is written after every step, float ``[*batch, 1]`` (the shape of ``done`` and ``reward``), and as 0
    on reset. Like the per-step ``"cost"`` of TorchRL's Safety-Gymnasium wrappers it is an observation entry (in
    ``observation_spec``), so the env keeps its single reward key. It reads the ``done`` flag the transforms
    before it have written: put it after the ``StepCounter`` that truncates, and before transforms that rewrite
    the observation (normalisation, :class:`~torchrl_multicalf.objectives.TimeFraction`), so the goal test sees
    the state. A truncation the collector imposes (``max_frames_per_traj``) happens outside the env and is not seen.

    Called without an env, it reads and writes the tensordict it is given: pass a step's ``"next"`` entries.

    Args:
        in_goal (callable, optional): ``[*batch, obs_dim]`` observation to a bool ``[*batch, 1]`` (or ``[*batch]``)
            flag. Defaults to ``None``: give ``box``.

    Keyword Args:
        box (tuple, optional): ``(center, half_widths)``, two sequences of floats: a box on the observation.
            Defaults to ``None``: give ``in_goal``.
        in_key (NestedKey): the observation. Defaults to ``"observation"``.
        out_key (NestedKey): the cost. Defaults to ``"cost"``.
        done_key (NestedKey): the episode-end flag (terminated or truncated). Defaults to ``"done"``.

    Examples:
        >>> from tensordict import TensorDict
        >>> cost = TerminalCost(box=((0.0,), (0.5,)))     # the goal: |x| < 0.5
        >>> step = TensorDict(observation=torch.tensor([[0.1], [0.9], [0.9], [0.1]]),
        ...                   done=torch.tensor([[True], [True], [False], [False]]), batch_size=[4])
        >>> cost(step)["cost"].flatten().tolist()        # ends inside, ends outside, not ended (twice)
        [0.0, 1.0, 0.0, 0.0]

        On an env (:class:`~torchrl_multicalf.testing.MockEnv`: the observation is ``[t, x]``, episodes of 3 steps):

        >>> from torchrl.envs import TransformedEnv
        >>> from torchrl_multicalf.testing import MockEnv
        >>> env = TransformedEnv(MockEnv([3]), TerminalCost(lambda obs: obs[..., 1:] < 1.5))
        >>> ro = env.rollout(6, lambda td: td.set("action", torch.ones(1, 1)), break_when_any_done=False)
        >>> ro["next", "cost"].flatten().tolist()         # x = 3 at each episode's end: outside
        [0.0, 0.0, 1.0, 0.0, 0.0, 1.0]
    """

    def __init__(
        self,
        in_goal: Callable[[torch.Tensor], torch.Tensor] | None = None,
        *,
        box: tuple[Sequence[float], Sequence[float]] | None = None,
        in_key: NestedKey = "observation",
        out_key: NestedKey = "cost",
        done_key: NestedKey = "done",
    ) -> None:
        try:  # the package's one goal test, and its argument checks
            goal = GoalFlag(in_goal, box=box, in_key=in_key)
        except (TypeError, ValueError) as err:
            raise type(err)(f"TerminalCost: {err}") from err
        super().__init__(in_keys=[in_key, done_key], out_keys=[out_key])
        self.goal = goal

    def _cost(self, observation: torch.Tensor, done: torch.Tensor) -> torch.Tensor:
        in_goal = self.goal.in_goal(observation)
        if done.shape != in_goal.shape:
            raise ValueError(
                f"TerminalCost: the done flag has shape {list(done.shape)} and the goal flag {list(in_goal.shape)}; "
                "expected one shape, [*batch, 1]."
            )
        return (done.to(torch.bool) & ~in_goal).to(torch.get_default_dtype())

    def _call(self, next_tensordict: TensorDictBase) -> TensorDictBase:
        observation_key, done_key = self.in_keys
        observation = next_tensordict.get(observation_key, None)
        done = next_tensordict.get(done_key, None)
        for key, value in ((observation_key, observation), (done_key, done)):
            if value is None:
                raise KeyError(f"TerminalCost reads {key!r}, which the tensordict does not hold.")
        next_tensordict.set(self.out_keys[0], self._cost(observation, done))
        return next_tensordict

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        """The cost of the step whose post-step entries ``tensordict`` holds (no env needed)."""
        return self._call(tensordict)

    def _reset(self, tensordict: TensorDictBase, tensordict_reset: TensorDictBase) -> TensorDictBase:
        done = tensordict_reset.get(self.in_keys[1])
        tensordict_reset.set(self.out_keys[0], torch.zeros(done.shape, device=done.device))
        return tensordict_reset

    def transform_observation_spec(self, observation_spec: Composite) -> Composite:
        observation_spec[self.out_keys[0]] = Bounded(
            low=0.0,
            high=1.0,
            shape=(*observation_spec.shape, 1),
            dtype=torch.get_default_dtype(),
            device=observation_spec.device,
        )
        return observation_spec

    def __repr__(self) -> str:
        goal = f"box={self.goal.box}" if self.goal.box is not None else f"in_goal={self.goal._in_goal!r}"
        return f"{type(self).__name__}({goal}, in_keys={self.in_keys}, out_key={self.out_keys[0]!r})"
