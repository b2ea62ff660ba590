"""A discretised double integrator with bounded noise: a native, batched TorchRL env with a known goal set."""

from __future__ import annotations

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Composite, Unbounded
from torchrl.envs import EnvBase, InitTracker, RewardSum, StepCounter, TransformedEnv

__all__ = ["LinearSystemEnv", "double_integrator", "make_linear_system_env"]


def double_integrator(dt: float = 0.1) -> tuple[torch.Tensor, torch.Tensor]:
    r"""Zero-order-hold discretisation of :math:`\ddot p = u`: state :math:`(p, \dot p)`.

    Examples:
        >>> A, B = double_integrator(0.5)
        >>> A.tolist(), B.tolist()
        ([[1.0, 0.5], [0.0, 1.0]], [[0.125], [0.5]])
    """
    A = torch.tensor([[1.0, dt], [0.0, 1.0]], dtype=torch.float64)
    B = torch.tensor([[0.5 * dt * dt], [dt]], dtype=torch.float64)
    return A, B


class LinearSystemEnv(EnvBase):
    r""":math:`x_{t+1} = A x_t + B u_t + w_t` with :math:`\|w_t\|_\infty \le w_{\max}`, batched in torch.

    The goal set is the ball :math:`G = \{\|x\|_2 \le r_G\}`; every step writes
    ``"goal_distance"`` :math:`d_G(x) = \max(\|x\|_2 - r_G, 0)`. The reward is the negative LQR
    stage cost :math:`-(x^\top Q x + u^\top R u)` with :math:`Q = I`, :math:`R = r\,I`. Initial
    states are uniform in :math:`[-x_{0,\max}, x_{0,\max}]^n`; the noise is uniform in the
    :math:`w_{\max}` box. Actions are clipped to ``[-u_max, u_max]``.

    Args:
        A (torch.Tensor): ``[n, n]`` dynamics. Defaults to ``double_integrator()``'s.
        B (torch.Tensor): ``[n, m]`` input matrix.

    Keyword Args:
        w_max (float): noise bound. Defaults to ``0.002``.
        x0_max (float): initial-state box half-width. Defaults to ``1.0``.
        goal_radius (float): :math:`r_G`. Defaults to ``0.1``.
        u_max (float): action bound. Defaults to ``10.0``.
        r (float): control cost weight. Defaults to ``0.1``.
        batch_size (sequence of int): env batch. Defaults to ``()``.
        device (torch.device, optional): device. Defaults to ``None``.

    Examples:
        >>> env = LinearSystemEnv(batch_size=[4])
        >>> _ = env.set_seed(0)
        >>> ro = env.rollout(3)
        >>> ro["next", "goal_distance"].shape
        torch.Size([4, 3, 1])
    """

    def __init__(
        self,
        A: torch.Tensor | None = None,
        B: torch.Tensor | None = None,
        *,
        w_max: float = 0.002,
        x0_max: float = 1.0,
        goal_radius: float = 0.1,
        u_max: float = 10.0,
        r: float = 0.1,
        batch_size=(),
        device=None,
    ) -> None:
        super().__init__(device=device, batch_size=torch.Size(batch_size))
        if A is None or B is None:
            A, B = double_integrator()
        A, B = torch.as_tensor(A, dtype=torch.float32), torch.as_tensor(B, dtype=torch.float32)
        if A.dim() != 2 or A.shape[0] != A.shape[1] or B.dim() != 2 or B.shape[0] != A.shape[0]:
            raise ValueError(f"A must be [n, n] and B [n, m]; got {tuple(A.shape)} and {tuple(B.shape)}.")
        for name, value in (("w_max", w_max), ("x0_max", x0_max), ("u_max", u_max), ("r", r)):
            if not value >= 0:
                raise ValueError(f"{name} must be >= 0; got {value!r}.")
        if not goal_radius > 0:
            raise ValueError(f"goal_radius must be positive; got {goal_radius!r}.")
        self.register_buffer("A", A.to(self.device or "cpu"))
        self.register_buffer("B", B.to(self.device or "cpu"))
        self.w_max, self.x0_max, self.goal_radius, self.u_max, self.r = w_max, x0_max, goal_radius, u_max, r
        n, m = A.shape[0], B.shape[1]
        b = self.batch_size
        self.observation_spec = Composite(observation=Unbounded((*b, n)), goal_distance=Unbounded((*b, 1)), shape=b)
        self.action_spec = Bounded(-u_max, u_max, shape=(*b, m))
        self.reward_spec = Unbounded((*b, 1))
        self._gen = torch.Generator(device=self.device or "cpu")

    def _set_seed(self, seed: int | None) -> None:
        self._gen.manual_seed(int(seed) if seed is not None else torch.seed())

    def goal_distance(self, x: torch.Tensor) -> torch.Tensor:
        """:math:`d_G(x) = \\max(\\|x\\| - r_G, 0)`, shape ``[..., 1]``."""
        return (x.norm(dim=-1, keepdim=True) - self.goal_radius).clamp_min(0.0)

    def _uniform(self, shape, bound: float) -> torch.Tensor:
        u = torch.rand(shape, generator=self._gen, device=self.A.device)
        return (2 * u - 1) * bound

    def _reset(self, tensordict: TensorDictBase | None) -> TensorDictBase:
        n = self.A.shape[0]
        x = self._uniform((*self.batch_size, n), self.x0_max)
        if tensordict is not None and "_reset" in tensordict.keys() and "observation" in tensordict.keys():
            x = torch.where(tensordict.get("_reset"), x, tensordict.get("observation"))
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=x.device)
        return TensorDict(
            observation=x,
            goal_distance=self.goal_distance(x),
            done=done,
            terminated=done.clone(),
            batch_size=self.batch_size,
        )

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        x = tensordict.get("observation")
        u = tensordict.get("action").clamp(-self.u_max, self.u_max)
        w = self._uniform(x.shape, self.w_max)
        cost = (x * x).sum(-1, keepdim=True) + self.r * (u * u).sum(-1, keepdim=True)
        x_next = x @ self.A.T + u @ self.B.T + w
        done = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=x.device)
        return TensorDict(
            observation=x_next,
            goal_distance=self.goal_distance(x_next),
            reward=-cost,
            done=done,
            terminated=done.clone(),
            batch_size=self.batch_size,
        )


def make_linear_system_env(
    *,
    num_envs: int = 1,
    max_episode_steps: int = 100,
    seed: int | None = None,
    dt: float = 0.1,
    **env_kwargs,
) -> TransformedEnv:
    """The double integrator with the transforms of :func:`~torchrl_multicalf.envs.make_gym_env`, for training.

    ``StepCounter(max_episode_steps)`` (the system itself never terminates), ``InitTracker`` and ``RewardSum``,
    over a :class:`LinearSystemEnv` of ``num_envs`` sub-envs (``1``: unbatched) built from
    :func:`~torchrl_multicalf.envs.linear_system.double_integrator` ``(dt)``.

    Keyword Args:
        num_envs (int): sub-envs; ``1`` gives an unbatched env. Defaults to ``1``.
        max_episode_steps (int): truncation horizon. Defaults to ``100``.
        seed (int or None): passed to ``env.set_seed``. Defaults to ``None``.
        dt (float): time step. Defaults to ``0.1``.
        **env_kwargs: :class:`LinearSystemEnv` keywords (``w_max``, ``x0_max``, ``goal_radius``, ``u_max``, ``r``).

    Examples:
        >>> env = make_linear_system_env(num_envs=2, max_episode_steps=4, seed=0, u_max=5.0)
        >>> ro = env.rollout(6, break_when_any_done=False)
        >>> ro["next", "step_count"][0].flatten().tolist(), env.action_spec.high.flatten().tolist()
        ([1, 2, 3, 4, 1, 2], [5.0, 5.0])
    """
    if not isinstance(num_envs, int) or num_envs < 1:
        raise ValueError(f"num_envs must be a positive int; got {num_envs!r}.")
    base = LinearSystemEnv(*double_integrator(dt), batch_size=[] if num_envs == 1 else [num_envs], **env_kwargs)
    env = TransformedEnv(base)
    env.append_transform(StepCounter(max_steps=max_episode_steps))
    env.append_transform(InitTracker())
    env.append_transform(RewardSum())
    if seed is not None:
        env.set_seed(seed)
    return env
