r"""A critic that values a policy by simulating it: H steps on a copy of the MuJoCo simulator."""

from __future__ import annotations

import copy
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from tensordict.nn import InteractionType, TensorDictModuleBase, set_interaction_type
from tensordict.utils import NestedKey, unravel_key

from torchrl_multicalf.modules.branch import check_module, single_out_key
from torchrl_multicalf.mujoco_state import SIMULATOR_STATE_KEY, mujoco_env, read_state, state_spec

__all__ = ["SimulatorCritic"]


class SimulatorCritic(TensorDictModuleBase):
    r"""Values ``policy`` at the env's current state by simulating it for ``horizon`` steps on a copy of the simulator.

    For each env of the batch it restores a private copy of the Gymnasium MuJoCo env (a "shadow",
    ``gymnasium.make(env_name, **gym_kwargs)``) to the state in ``state_key`` (written by
    :class:`~torchrl_multicalf.envs.simulator_state.SimulatorState`), then lets ``policy`` act on the
    shadows for :math:`H` steps and writes to ``out_key``

    .. math::

        \hat V(s) = \sum_{k=0}^{K-1} \gamma^k r_k \; + \; \mathbb{1}[K = H]\, \gamma^H\, V(s_H),

    where :math:`r_k` is the reward of simulated step :math:`k` (as the env's own ``step`` computes it,
    in float64), :math:`K \le H` is the number of steps simulated: the sum stops after the step that
    terminates the episode (and, with ``max_episode_steps``, after the step at which the env's time
    limit truncates it), and :math:`V(s_H)` is the ``value`` module at the horizon's observation,
    added only when ``value`` is given and the episode neither terminated nor was truncated within
    the horizon. Without ``value`` it is the discounted H-step return. The output is float32, shape
    ``[*batch, 1]``.

    **Exactness.** The shadow is restored with ``mj_setState`` from MuJoCo's full integration state
    and stepped with the env's own Gymnasium ``step``, so rewards, observations and terminations are
    the real env's, bit for bit; the policy sees each observation cast to the dtype of the input's
    ``observation_key`` (float32 from :func:`~torchrl_multicalf.envs.make_gym_env`) and its first
    action is computed from the input's observation itself. So with a deterministic policy,
    :math:`\gamma = 1` and no ``value``, :math:`\hat V(s)` is the return the real env then collects in
    :math:`H` steps, up to the float32 rounding of the env's reported rewards
    (``tests/modules/test_simulator_critic.py`` measures a difference below 1e-5 over 20 steps
    on Hopper-v5, and equal simulator states). Observation transforms in the env other than the
    float32 cast (normalisation, frame stacking) are not replayed: keep them inside the policy, as
    ``torchrl_multicalf.agents.loaders.load_ppo`` does.

    **Batching and cost.** One shadow per env of the (flattened) batch, up to ``max_shadows``, created
    at the first call; ``policy`` is called once per simulated step on the batch of envs still running, under
    ``torch.no_grad()`` and ``exploration_type``. The shadows are scratch space, fully overwritten
    from ``state_key`` at each call: no per-env state lives in the module. The cost is
    :math:`H \times` batch simulated steps per call, about 80% of it in Gymnasium's own ``step``.
    ``benchmarks/bench_simulator_critic.py`` (2 shared CPU cores, one torch thread, batch 30, TD3 and
    PPO actors) measured 3,500-4,200 simulated Hopper-v5 steps/s in its recorded run
    (``benchmarks/results/bench_simulator_critic.txt``; 2,000-3,700 in two runs on a busier machine):
    0.8-0.9x the rate of a bare Gymnasium step and about 3x the env steps/s of the batched
    ``make_gym_env`` being valued; 0.16-0.17 s per call at H = 20, 0.7-0.8 s at H = 100. A Multi-CALF
    or lookahead decision with simulator critics for both policies costs two calls.
    ``policy`` must be stateless (it reads ``observation_key`` only). The module steps Python
    simulators, so a Multi-CALF policy holding it runs eager: neither ``compile_policy`` nor
    ``export_policy`` applies.

    Args:
        policy (TensorDictModuleBase): reads ``observation_key``, writes ``action_key`` (e.g. an actor of
            ``torchrl_multicalf.agents.loaders.load_td3`` or ``load_ppo``).
        env_name (str): the Gymnasium id of the env, e.g. ``"Hopper-v5"`` (a MuJoCo env).

    Keyword Args:
        horizon (int): :math:`H`, steps simulated (>= 1).
        gamma (float): discount :math:`\gamma \in [0, 1]`, that of the policy's training. Defaults to ``0.99``.
        value (TensorDictModuleBase, optional): :math:`V` at the horizon, one out_key (e.g. PPO's value or
            TD3's :class:`~torchrl_multicalf.TwinQValue`, which is then fed the policy's action at
            :math:`s_H`). Defaults to ``None`` (none).
        gym_kwargs (dict, optional): passed to ``gymnasium.make`` for the shadows: those of the real env.
            Defaults to ``None``.
        max_episode_steps (int, optional): the env's time limit; with it the critic reads
            ``step_count_key`` and stops the sum where the env would truncate. Defaults to ``None``
            (the horizon alone).
        q_function (bool): the first simulated step takes the input's ``action_key`` instead of the
            policy's action, so the module is :math:`\hat Q(s, a)` (for ``comparator="same_critic"``).
            Defaults to ``False``.
        observation_key (NestedKey): the policy's input. Defaults to ``"observation"``.
        action_key (NestedKey): the policy's output. Defaults to ``"action"``.
        state_key (NestedKey): the simulator state. Defaults to ``"simulator_state"``.
        step_count_key (NestedKey): the step in the episode (``StepCounter``'s). Defaults to ``"step_count"``.
        out_key (NestedKey): where :math:`\hat V` is written. Defaults to ``"simulated_value"``.
        first_episode_key (NestedKey, optional): an
            :class:`~torchrl_multicalf.envs.episode_index.EpisodeIndex` entry; with it only the envs in
            their first episode since ``env.reset()`` (index 0) are simulated, and the others are valued NaN
            (not simulated: a study that counts first episodes only does not pay for the rest of a batched
            rollout). Defaults to ``None`` (every env is simulated).
        exploration_type (InteractionType, optional): the policy acts under it in simulation;
            ``None`` keeps the caller's. Defaults to ``InteractionType.DETERMINISTIC``.
        max_shadows (int): the most simulator copies kept: a larger (flattened) batch, e.g. a whole
            ``[envs, steps]`` rollout valued after the fact, is simulated in chunks of this many envs
            (a Hopper-v5 copy holds about 1.1 MB here). Defaults to ``64``.

    Examples:
        >>> import torch
        >>> from torchrl_multicalf.agents.loaders import load_td3
        >>> from torchrl_multicalf.envs import make_gym_env
        >>> env = make_gym_env("Hopper-v5", num_envs=2, seed=0, simulator_state=True)
        >>> actor, _ = load_td3("checkpoints/hopper-v5/td3.pt")
        >>> critic = SimulatorCritic(actor, "Hopper-v5", horizon=5, gamma=1.0)
        >>> td = critic(env.reset())
        >>> td["simulated_value"].shape
        torch.Size([2, 1])
        >>> real = env.rollout(5, actor, auto_reset=False, tensordict=td)   # the same 5 steps, for real
        >>> torch.allclose(td["simulated_value"], real["next", "reward"].sum(1), atol=1e-5)
        True
    """

    def __init__(
        self,
        policy: TensorDictModuleBase,
        env_name: str,
        *,
        horizon: int,
        gamma: float = 0.99,
        value: TensorDictModuleBase | None = None,
        gym_kwargs: dict | None = None,
        max_episode_steps: int | None = None,
        q_function: bool = False,
        observation_key: NestedKey = "observation",
        action_key: NestedKey = "action",
        state_key: NestedKey = SIMULATOR_STATE_KEY,
        step_count_key: NestedKey = "step_count",
        out_key: NestedKey = "simulated_value",
        first_episode_key: NestedKey | None = None,
        exploration_type: InteractionType | None = InteractionType.DETERMINISTIC,
        max_shadows: int = 64,
    ) -> None:
        super().__init__()
        check_module(policy, "policy")
        if value is not None:
            check_module(value, "value")
        if not isinstance(env_name, str):
            raise TypeError(f"env_name must be a Gymnasium id (str), e.g. 'Hopper-v5'; got {env_name!r}.")
        if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
            raise ValueError(f"horizon must be an int >= 1 (simulated steps); got {horizon!r}.")
        if not 0.0 <= float(gamma) <= 1.0:
            raise ValueError(f"gamma must be in [0, 1]; got {gamma!r}.")
        if max_episode_steps is not None and (
            isinstance(max_episode_steps, bool) or not isinstance(max_episode_steps, int) or max_episode_steps < 1
        ):
            raise ValueError(f"max_episode_steps must be a positive int or None; got {max_episode_steps!r}.")
        if isinstance(max_shadows, bool) or not isinstance(max_shadows, int) or max_shadows < 1:
            raise ValueError(f"max_shadows must be an int >= 1; got {max_shadows!r}.")
        self.max_shadows = max_shadows
        self.policy = policy
        self.value = value
        self.env_name = env_name
        self.horizon = horizon
        self.gamma = float(gamma)
        self.gym_kwargs = dict(gym_kwargs or {})
        self.max_episode_steps = max_episode_steps
        self.q_function = bool(q_function)
        self.observation_key = unravel_key(observation_key)
        self.action_key = unravel_key(action_key)
        self.state_key = unravel_key(state_key)
        self.step_count_key = unravel_key(step_count_key)
        self.exploration_type = exploration_type
        self.value_key = single_out_key(value, "value") if value is not None else None
        self._value_reads_action = value is not None and self.action_key in [unravel_key(k) for k in value.in_keys]
        in_keys = [self.observation_key, self.state_key]
        if max_episode_steps is not None:
            in_keys.append(self.step_count_key)
        if self.q_function:
            in_keys.append(self.action_key)
        self.first_episode_key = None if first_episode_key is None else unravel_key(first_episode_key)
        if self.first_episode_key is not None:
            in_keys.append(self.first_episode_key)
        self.in_keys = in_keys
        self.out_keys = [unravel_key(out_key)]
        self._shadows: list[Any] = []
        self._state_size: int | None = None

    def __getstate__(self) -> dict:
        # the shadows are scratch simulators, rebuilt on demand (MuJoCo envs do not pickle)
        state = self.__dict__.copy()
        state["_shadows"] = []
        return state

    def __deepcopy__(self, memo: dict) -> SimulatorCritic:
        clone = type(self).__new__(type(self))
        memo[id(self)] = clone
        for name, item in self.__getstate__().items():
            setattr(clone, name, copy.deepcopy(item, memo))
        return clone

    def _make_shadow(self) -> Any:
        import gymnasium as gym

        shadow = mujoco_env(gym.make(self.env_name, **self.gym_kwargs))
        shadow.reset(seed=0)
        return shadow

    def _shadows_for(self, n: int) -> list[Any]:
        while len(self._shadows) < n:
            self._shadows.append(self._make_shadow())
        if self._state_size is None:
            import mujoco

            self._state_size = int(mujoco.mj_stateSize(self._shadows[0].model, state_spec()))
        return self._shadows[:n]

    def _get(self, tensordict: TensorDictBase, key: NestedKey, what: str) -> torch.Tensor:
        item = tensordict.get(key, None)
        if item is None:
            raise KeyError(
                f"SimulatorCritic reads {what} from {key!r}, which the input lacks (it has "
                f"{sorted(map(str, tensordict.keys(True, True)))}). Build the env with "
                "make_gym_env(..., simulator_state=True) (or put SimulatorState() on each sub-env)."
                if key == self.state_key
                else f"SimulatorCritic reads {what} from {key!r}, which the input lacks."
            )
        return item

    def _act(self, observation: torch.Tensor) -> torch.Tensor:
        td = self.policy(TensorDict({self.observation_key: observation}, batch_size=observation.shape[:1]))
        action = td.get(self.action_key, None)
        if action is None:
            raise KeyError(
                f"policy ({type(self.policy).__name__}) did not write the action key {self.action_key!r}; it wrote "
                f"{sorted(map(str, td.keys(True, True)))}."
            )
        return action

    @torch.no_grad()
    def simulate(self, tensordict: TensorDictBase) -> TensorDict:
        r"""Runs the simulation and returns what :meth:`forward` is made of, per env (shape ``[*batch]``):

        ``"return"`` (float64, ``[*batch, 1]``, :math:`\sum_{k<K} \gamma^k r_k`), ``"steps"`` (:math:`K`, int64),
        ``"terminated"`` and ``"truncated"`` (bool, whether the episode ended within the horizon), and at the last
        simulated step ``observation_key`` (the policy's dtype) and ``state_key`` (float64).

        Examples:
            >>> from torchrl_multicalf.envs import make_gym_env
            >>> from torchrl_multicalf.testing import ConstantActor
            >>> env = make_gym_env("Hopper-v5", num_envs=2, seed=0, simulator_state=True)
            >>> critic = SimulatorCritic(ConstantActor([1.0, 1.0, 1.0]), "Hopper-v5", horizon=50)
            >>> out = critic.simulate(env.reset())
            >>> out["steps"].flatten().tolist(), out["terminated"].flatten().tolist()   # it falls within 50 steps
            ([21, 22], [True, True])
        """
        with set_interaction_type(self.exploration_type):
            return self._simulate(tensordict)

    def _simulate(self, tensordict: TensorDictBase) -> TensorDict:
        batch = tensordict.batch_size
        self._get(tensordict, self.observation_key, "the observation")
        state = self._get(tensordict, self.state_key, "the simulator state")
        self._shadows_for(1)
        if state.shape != (*batch, self._state_size) or state.dtype != torch.float64:
            raise ValueError(
                f"{self.state_key!r} must be a float64 MuJoCo state of shape [*batch, {self._state_size}] for "
                f"{self.env_name} (mjSTATE_INTEGRATION); got {state.dtype} of shape {tuple(state.shape)}. Was it "
                "cast to float32 (a DoubleToFloat without in_keys), or written by another env?"
            )
        for key, what in (
            (self.step_count_key, "the step count"),
            (self.action_key, "the action"),
            (self.first_episode_key, "the episode index"),
        ):
            if key in self.in_keys:
                self._get(tensordict, key, what)
        flat = tensordict.select(*self.in_keys).reshape(-1)
        chunks = [self._simulate_flat(chunk) for chunk in flat.split(self.max_shadows)]
        return torch.cat(chunks).reshape(batch)

    def _simulate_flat(self, tensordict: TensorDictBase) -> TensorDict:
        import mujoco

        observation = tensordict.get(self.observation_key)
        n = tensordict.batch_size[0]
        shadows = self._shadows_for(n)
        spec = state_spec()
        states = tensordict.get(self.state_key).detach().cpu().numpy()
        for shadow, row in zip(shadows, states, strict=True):
            mujoco.mj_setState(shadow.model, shadow.data, np.ascontiguousarray(row), spec)
        obs = observation.clone()
        next_obs = np.empty(tuple(obs.shape), dtype=np.float64)  # this step's observations, cast once per step
        remaining = torch.full((n,), self.horizon, dtype=torch.int64)
        if self.max_episode_steps is not None:
            step_count = tensordict.get(self.step_count_key).reshape(n).cpu()
            remaining = remaining.clamp(max=(self.max_episode_steps - step_count).clamp(min=0))
        skipped = torch.zeros(n, dtype=torch.bool)
        if self.first_episode_key is not None:
            skipped = tensordict.get(self.first_episode_key).reshape(n).cpu() != 0
            remaining = torch.where(skipped, 0, remaining)
        returns = np.zeros(n, dtype=np.float64)
        steps = torch.zeros(n, dtype=torch.int64)
        ended = np.zeros(n, dtype=bool)
        running = torch.arange(n)[remaining > 0]
        first_action = None
        if self.q_function:
            first_action = tensordict.get(self.action_key)
        discount = 1.0
        for k in range(self.horizon):
            if running.numel() == 0:
                break
            if first_action is not None and k == 0:
                action = first_action[running]
            else:
                action = self._act(obs[running])
            actions = action.detach().cpu().numpy()
            rows = running.numpy()
            for row, i in enumerate(rows.tolist()):
                next_obs[i], reward, ended[i], _, _ = shadows[i].step(actions[row])
                returns[i] += discount * float(reward)
            obs[running] = torch.from_numpy(next_obs[rows]).to(obs.dtype)
            steps[running] += 1
            discount *= self.gamma
            running = running[torch.from_numpy(~ended[rows]) & (steps[running] < remaining[running])]
        returns[skipped.numpy()] = np.nan
        terminated = torch.from_numpy(ended)
        truncated = ~terminated & (steps < self.horizon)
        final_state = torch.from_numpy(np.stack([read_state(shadow) for shadow in shadows]))
        return TensorDict(
            {
                "return": torch.from_numpy(returns).reshape(n, 1),
                "steps": steps.reshape(n, 1),
                "terminated": terminated.reshape(n, 1),
                "truncated": truncated.reshape(n, 1),
                self.observation_key: obs,
                self.state_key: final_state,
            },
            batch_size=[n],
        )

    @torch.no_grad()
    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        with set_interaction_type(self.exploration_type):
            out = self._simulate(tensordict)
            value = out["return"]
            if self.value is not None:
                alive = ~(out["terminated"] | out["truncated"])
                horizon_td = TensorDict({self.observation_key: out[self.observation_key]}, batch_size=out.batch_size)
                if self._value_reads_action:
                    flat = horizon_td.reshape(-1)
                    horizon_td.set(self.action_key, self._act(flat[self.observation_key]).reshape(*out.batch_size, -1))
                bootstrap = self.value(horizon_td).get(self.value_key).to(torch.float64)
                value = value + torch.where(alive, self.gamma**self.horizon * bootstrap, torch.zeros_like(bootstrap))
        tensordict.set(self.out_keys[0], value.to(torch.float32))
        return tensordict
