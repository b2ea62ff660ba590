"""A tiny deterministic env and mock actors and critics, so tests, doctests and tutorials need no MuJoCo."""

from __future__ import annotations

from collections.abc import Sequence

import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import TensorDictModule
from tensordict.utils import NestedKey
from torch import nn
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["ConstantActor", "LinearValue", "MockEnv"]


class MockEnv(EnvBase):
    """Deterministic env whose sub-envs have episodes of chosen, different lengths.

    The observation is ``[t, x]``: the step index in the episode and the running sum of the
    first action component. The reward is that action component. Sub-env ``i`` terminates
    after ``episode_lengths[i]`` steps; a partial reset (``"_reset"``) restarts only the
    envs it flags.

    Args:
        episode_lengths (int or sequence of int): one length per sub-env; an int gives an
            unbatched env.

    Keyword Args:
        action_dim (int): action size. Defaults to ``1``.
        device (torch.device, optional): env device. Defaults to ``None``.

    Examples:
        >>> env = MockEnv([2, 3])
        >>> ro = env.rollout(4, break_when_any_done=False)
        >>> ro["next", "done"].squeeze(-1).int().tolist()
        [[0, 1, 0, 1], [0, 0, 1, 0]]
        >>> ro["observation"][..., 0].tolist()
        [[0.0, 1.0, 0.0, 1.0], [0.0, 1.0, 2.0, 0.0]]
    """

    def __init__(
        self,
        episode_lengths: int | Sequence[int],
        *,
        action_dim: int = 1,
        device: torch.device | str | None = None,
    ) -> None:
        if isinstance(episode_lengths, int):
            lengths = torch.tensor([episode_lengths])
            batch_size: tuple[int, ...] = ()
        else:
            lengths = torch.tensor(list(episode_lengths))
            batch_size = (len(lengths),)
        if lengths.numel() == 0 or bool((lengths < 1).any()):
            raise ValueError(f"episode_lengths must be positive ints; got {episode_lengths!r}.")
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        self.register_buffer("lengths", lengths.reshape(*batch_size, 1).to(self.device or "cpu"))
        b = self.batch_size
        self.observation_spec = Composite(observation=Unbounded((*b, 2)), shape=b)
        self.action_spec = Bounded(-1.0, 1.0, shape=(*b, action_dim))
        self.reward_spec = Unbounded((*b, 1))

    def _zero_state(self) -> torch.Tensor:
        return torch.zeros((*self.batch_size, 2), device=self.device)

    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        obs = self._zero_state()
        if tensordict is not None and "_reset" in tensordict.keys():
            reset = tensordict.get("_reset")
            obs = torch.where(reset, obs, tensordict.get("observation", obs))
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return TensorDict(observation=obs, done=done, terminated=done.clone(), batch_size=self.batch_size)

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        obs = tensordict.get("observation")
        a = tensordict.get("action")[..., :1]
        t = obs[..., :1] + 1
        x = obs[..., 1:] + a
        terminated = t >= self.lengths
        return TensorDict(
            observation=torch.cat([t, x], -1),
            reward=a.clone(),
            done=terminated.clone(),
            terminated=terminated,
            batch_size=self.batch_size,
        )

    def _set_seed(self, seed: int | None) -> None:
        return None


class _Constant(nn.Module):
    value: torch.Tensor

    def __init__(self, value: torch.Tensor) -> None:
        super().__init__()
        self.register_buffer("value", value)

    def forward(self, observation: torch.Tensor) -> torch.Tensor:
        return self.value.expand(*observation.shape[:-1], *self.value.shape).clone()


class ConstantActor(TensorDictModule):
    """An actor that always outputs ``value`` (one per env).

    Args:
        value (sequence of float or torch.Tensor): the action.

    Keyword Args:
        in_key (NestedKey): observation key. Defaults to ``"observation"``.
        out_key (NestedKey): action key. Defaults to ``"action"``.

    Examples:
        >>> actor = ConstantActor([0.5])
        >>> actor(TensorDict(observation=torch.zeros(3, 2), batch_size=[3]))["action"].flatten().tolist()
        [0.5, 0.5, 0.5]
    """

    def __init__(self, value, *, in_key: NestedKey = "observation", out_key: NestedKey = "action") -> None:
        super().__init__(
            _Constant(torch.as_tensor(value, dtype=torch.float32)),
            in_keys=[in_key],
            out_keys=[out_key],
        )


class _Linear(nn.Module):
    weight: torch.Tensor
    bias: torch.Tensor

    def __init__(self, weight: torch.Tensor, bias: float) -> None:
        super().__init__()
        self.register_buffer("weight", weight)
        self.register_buffer("bias", torch.tensor(float(bias)))

    def forward(self, *inputs: torch.Tensor) -> torch.Tensor:
        x = torch.cat(inputs, -1)
        return (x * self.weight).sum(-1, keepdim=True) + self.bias


class LinearValue(TensorDictModule):
    """A mock critic ``V = <w, cat(inputs)> + b`` written to ``out_key``.

    With ``in_keys=["action", "observation"]`` it plays a Q-function.

    Args:
        weight (sequence of float): one weight per concatenated input feature.

    Keyword Args:
        bias (float): offset. Defaults to ``0.0``.
        in_keys (sequence of NestedKey): inputs. Defaults to ``["observation"]``.
        out_key (NestedKey): output. Defaults to ``"state_value"``.

    Examples:
        >>> v = LinearValue([1.0, 2.0], bias=-1.0)
        >>> v(TensorDict(observation=torch.tensor([3.0, 1.0])))["state_value"].tolist()
        [4.0]
    """

    def __init__(
        self,
        weight,
        *,
        bias: float = 0.0,
        in_keys: Sequence[NestedKey] = ("observation",),
        out_key: NestedKey = "state_value",
    ) -> None:
        super().__init__(
            _Linear(torch.as_tensor(weight, dtype=torch.float32), bias),
            in_keys=list(in_keys),
            out_keys=[out_key],
        )
