"""The control tasks' cells: a rule at a budget on a stage, run on the published trials, and its statistics.

The protocol is registered in ``docs/results/control_tasks.md``: the budgets of the six modes, the
threshold per task, the rules (the CALF wrapper's rule, Multi-CALF with either improvement, and the
ablations), the components and the statistics. ``studies/control_tasks/run_cells.py`` runs the cells.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from tensordict.nn import TensorDictModuleBase
from torchrl.envs import Compose, EnvBase, InitTracker, TransformedEnv
from torchrl.envs.utils import ExplorationType, set_exploration_type

from studies.control_tasks.tasks import TASKS, ControlTask, task_goal_flag
from torchrl_multicalf.envs.control_trials import ControlTrialsEnv
from torchrl_multicalf.evaluation.stats import clopper_pearson, published_half_width
from torchrl_multicalf.modules.multicalf_module import MultiCALFModule
from torchrl_multicalf.modules.options import MultiCALFOptions
from torchrl_multicalf.schedules import GeometricRelax

__all__ = [
    "COMPONENTS",
    "FALLBACK_VALUES",
    "MODES",
    "NU",
    "RULES",
    "CellOutcome",
    "CellRule",
    "budget_decay",
    "load_components",
    "make_cell_policy",
    "make_trials_env",
    "published_fallback",
    "relax_for",
    "rule_options",
    "run_cell",
]

ROOT = Path(__file__).resolve().parents[2]

#: The published modes and their budgets, each the mean of :math:`\rho_t` over the horizon (0 means ``p_relax = 0``).
MODES: dict[str, float] = {
    "conservative": 0.0,
    "guarded": 0.10,
    "moderate": 0.35,
    "balanced": 0.50,
    "high": 0.70,
    "almost_open": 0.95,
}
#: The published threshold :math:`\nu` per task, for every rule.
NU: dict[str, float] = {"pendulum": 0.015502, "cartpole": 0.050876}
#: The fallbacks' fitted values (gamma 0.98), relative to the repository root.
FALLBACK_VALUES: dict[str, str] = {
    "pendulum": "checkpoints/fallback_values/pendulum_energy_swing_up_value.pt",
    "cartpole": "checkpoints/fallback_values/cartpole_swing_up_value.pt",
}
#: The component cells, the base alone (per stage) and the fallback alone (per task).
COMPONENTS: tuple[str, ...] = ("base", "fallback")
#: The coins' seed of every combined cell (counter-based coins keyed by :math:`V_b(S_0)`).
COIN_SEED = 0


@dataclass(frozen=True)
class CellRule:
    """How a combined cell decides between the base and the fallback.

    Args:
        name (str): the rule's name in the cells' file names and tables.
        family (str): ``"calf"`` (the CALF wrapper's rule: ``comparator="calf"``, ``value_clip=0``) or
            ``"multicalf"`` (Algorithm 1, the fallback's fitted value as the alternative critic).
        improvement (str): Multi-CALF's improvement, ``"paper"`` or ``"relative"``; ignored by ``"calf"``.
        goal_lock (bool): the fallback acts wherever the state is in the goal box.
        acceptance (str): ``"or"`` (a critic acceptance or the coin) or ``"and"`` (both). Multi-CALF is ``"and"``.

    Examples:
        >>> RULES["calf"]
        CellRule(name='calf', family='calf', improvement='paper', goal_lock=True, acceptance='or')
    """

    name: str
    family: Literal["calf", "multicalf"]
    improvement: Literal["paper", "relative"]
    goal_lock: bool
    acceptance: Literal["and", "or"]


#: The registered rules, (a), (b), (c) and the ablations.
RULES: dict[str, CellRule] = {
    rule.name: rule
    for rule in (
        CellRule("calf", "calf", "paper", goal_lock=True, acceptance="or"),
        CellRule("multicalf_paper", "multicalf", "paper", goal_lock=False, acceptance="and"),
        CellRule("multicalf_relative", "multicalf", "relative", goal_lock=False, acceptance="and"),
        CellRule("multicalf_paper_lock", "multicalf", "paper", goal_lock=True, acceptance="and"),
        CellRule("multicalf_relative_lock", "multicalf", "relative", goal_lock=True, acceptance="and"),
        CellRule("calf_nolock", "calf", "paper", goal_lock=False, acceptance="or"),
        CellRule("calf_and", "calf", "paper", goal_lock=True, acceptance="and"),
    )
}


def budget_decay(budget: float, horizon: int) -> float:
    r"""The :math:`\lambda` whose powers average ``budget`` over the horizon: :math:`\frac1T\sum_{t<T}\lambda^t = b`.

    That mean is :math:`(1 - \lambda^T) / (T (1 - \lambda))`, increasing in :math:`\lambda` from
    :math:`1/T` at 0 to 1 at 1: :meth:`~torchrl_multicalf.schedules.GeometricRelax.for_horizon_mean` with
    ``p_relax = 1`` (SciPy's ``brentq``, then the float64 nearest the budget).

    Args:
        budget (float): :math:`b`, in :math:`[1/T, 1)`.
        horizon (int): :math:`T \ge 1`.

    Examples:
        >>> round(budget_decay(0.10, 200), 6), round(budget_decay(0.10, 1000), 6)
        (0.950002, 0.99)
        >>> budget_decay(0.0, 200)
        Traceback (most recent call last):
        ...
        ValueError: budget must be in [1/horizon, 1) = [0.005, 1) for a decay in [0, 1) to give it; got 0.0.
    """
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be a positive int; got {horizon!r}.")
    if not isinstance(budget, (int, float)) or not 1.0 / horizon <= budget < 1.0:
        raise ValueError(
            f"budget must be in [1/horizon, 1) = [{1.0 / horizon:g}, 1) for a decay in [0, 1) to give it; "
            f"got {budget!r}."
        )
    return GeometricRelax.for_horizon_mean(budget, horizon).decay


def relax_for(mode: str, horizon: int) -> GeometricRelax:
    """The relax schedule of a mode: ``p_relax = 1`` and :func:`budget_decay`, or ``p_relax = 0`` for conservative.

    Examples:
        >>> relax_for("guarded", 1000)
        GeometricRelax(p_relax=1.0, decay=0.9900004319008555)
        >>> relax_for("conservative", 200).total()
        0.0
    """
    if mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}; got {mode!r}.")
    if MODES[mode] == 0.0:
        return GeometricRelax(p_relax=0.0, decay=0.0)
    return GeometricRelax(p_relax=1.0, decay=budget_decay(MODES[mode], horizon))


def rule_options(rule: CellRule | str, task: ControlTask | str, mode: str) -> MultiCALFOptions:
    """The registered options of a rule at a mode on a task (coins: ``seed=0``).

    Examples:
        >>> options = rule_options("calf_and", TASKS["pendulum"], "guarded")
        >>> options.comparator, options.acceptance, options.value_clip, options.nu, options.seed
        ('calf', 'and', 0.0, 0.015502, 0)
        >>> rule_options("multicalf_paper", TASKS["cartpole"], "high").improvement
        'paper'
    """
    rule, task = _rule(rule), _task(task)
    relax = relax_for(mode, task.horizon)
    nu = NU[task.name]
    if rule.family == "calf":
        options = MultiCALFOptions.calf_wrapper(nu=nu, relax=relax, seed=COIN_SEED)
        return options if rule.acceptance == "or" else options.replace(acceptance="and")
    return MultiCALFOptions(relax=relax, nu=nu, improvement=rule.improvement, seed=COIN_SEED)


def _rule(rule: CellRule | str) -> CellRule:
    if isinstance(rule, CellRule):
        return rule
    if rule not in RULES:
        raise ValueError(f"rule must be one of {list(RULES)}; got {rule!r}.")
    return RULES[rule]


def _task(task: ControlTask | str) -> ControlTask:
    if isinstance(task, ControlTask):
        return task
    if task not in TASKS:
        raise ValueError(f"task must be one of {list(TASKS)}; got {task!r}.")
    return TASKS[task]


def load_components(
    task: ControlTask | str, stage: str, *, root: Path = ROOT
) -> tuple[TensorDictModuleBase, TensorDictModuleBase, TensorDictModuleBase, TensorDictModuleBase]:
    """``(base_actor, base_value, fallback_actor, fallback_value)`` of a task's stage, from the shipped files.

    The base is the stage's registered SB3 PPO snapshot (``checkpoints/control_tasks/<task>/stages.json``,
    hash-checked) with its ``predict_values``; the fallback is the task's controller with its fitted
    value (:data:`FALLBACK_VALUES`, hash-checked).

    Examples:
        >>> from tensordict import TensorDict
        >>> base, base_value, fallback, fallback_value = load_components("pendulum", "High")
        >>> td = TensorDict(observation=torch.tensor([[1.0, 0.0, 0.0]]), batch_size=[1])
        >>> round(fallback_value(td)["state_value"].item(), 4)   # upright at rest: worth about 0
        0.0068
    """
    from torchrl_multicalf.agents import from_sb3, load_value
    from torchrl_multicalf.agents.checkpoint import verify_sha256
    from torchrl_multicalf.controllers import CartPoleSwingUpController, EnergySwingUpController

    task = _task(task)
    folder = root / "checkpoints" / "control_tasks" / task.name
    stages = json.loads((folder / "stages.json").read_text())["stages"]
    if stage not in stages:
        raise ValueError(f"stage must be one of {list(stages)}; got {stage!r}.")
    path = folder / f"ppo_{stage.lower()}_{stages[stage]['selected_steps']}_steps.zip"
    if not verify_sha256(path):
        raise FileNotFoundError(f"{path} is not listed in its folder's SHA256SUMS.")
    base_actor, base_value = from_sb3(path, algo="ppo")
    value_path = root / FALLBACK_VALUES[task.name]
    if not verify_sha256(value_path):
        raise FileNotFoundError(f"{value_path} is not listed in its folder's SHA256SUMS.")
    fallback = CartPoleSwingUpController() if task.name == "cartpole" else EnergySwingUpController()
    return base_actor, base_value, fallback, load_value(value_path)


def published_fallback(task: ControlTask | str) -> TensorDictModuleBase:
    """The task's fallback controller at the published precision: the cart-pole's force in float64
    (:class:`~torchrl_multicalf.controllers.cartpole_swing_up.CartPoleSwingUpController` with
    ``action_dtype=torch.float64``), which
    reproduces the published trials bit for bit; the Pendulum's energy controller as it is. The fallback-alone
    cells run it; inside a combination the fallback acts in float32, the dtype of the trials env's action spec.

    Examples:
        >>> published_fallback("cartpole").action_dtype
        torch.float64
    """
    from torchrl_multicalf.controllers import CartPoleSwingUpController, EnergySwingUpController

    if _task(task).name == "cartpole":
        return CartPoleSwingUpController(action_dtype=torch.float64)
    return EnergySwingUpController()


def make_cell_policy(
    rule: CellRule | str,
    task: ControlTask | str,
    mode: str,
    components: Sequence[TensorDictModuleBase],
) -> MultiCALFModule:
    """The combined policy of a cell: ``MultiCALFModule(base, base value, fallback, fallback value, options=...)``.

    With the rule's goal lock it reads ``"in_goal"``
    (:class:`~torchrl_multicalf.envs.GoalFlag`). It writes the diagnostics
    ``use_base`` and ``nonfinite``.

    Args:
        rule (CellRule or str): a rule of :data:`RULES`.
        task (ControlTask or str): the task.
        mode (str): a mode of :data:`MODES`.
        components (sequence): :func:`load_components`' four modules.
    """
    rule, task = _rule(rule), _task(task)
    base_actor, base_value, fallback, fallback_value = components
    return MultiCALFModule(
        base_actor,
        base_value,
        fallback,
        fallback_value,
        options=rule_options(rule, task, mode),
        goal_key="in_goal" if rule.goal_lock else None,
        diagnostics=("use_base", "nonfinite"),
    )


def make_trials_env(
    task: ControlTask | str, policy: TensorDictModuleBase | None = None, *, seeds: Sequence[int] | None = None
) -> EnvBase:
    """The task's trials as one env, with ``InitTracker``, the goal flag and the policy's primer.

    The trials: :class:`~torchrl_multicalf.envs.control_trials.ControlTrialsEnv`; the flag:
    :class:`~torchrl_multicalf.envs.GoalFlag`; the primer: a
    :class:`~torchrl_multicalf.MultiCALFModule`'s ``make_tensordict_primer()`` (none for a single policy).

    Examples:
        >>> env = make_trials_env("cartpole", seeds=[20260801, 20260802])
        >>> sorted(env.reset().keys())
        ['done', 'in_goal', 'is_init', 'observation', 'terminated', 'truncated']
    """
    task = _task(task)
    transforms = [InitTracker(), task_goal_flag(task)]
    if isinstance(policy, MultiCALFModule):
        transforms.append(policy.make_tensordict_primer())
    trials = ControlTrialsEnv(task.env_id, seeds=task.seeds if seeds is None else seeds, horizon=task.horizon)
    return TransformedEnv(trials, Compose(*transforms))


@dataclass
class CellOutcome:
    """What a cell gives, per trial, in trial order.

    Attributes:
        seeds (np.ndarray): the trials' reset seeds, ``[N]``.
        returns (np.ndarray): float32 sums of the float32 rewards, ``[N]``.
        goal (np.ndarray): final observation in the goal box, ``[N]`` bool.
        fallback_steps (np.ndarray): steps at which the fallback's action was executed, ``[N]`` int.
        nonfinite_steps (np.ndarray): steps with a non-finite critic value (the fallback acted), ``[N]`` int.
        horizon (int): steps per trial.
    """

    seeds: np.ndarray
    returns: np.ndarray
    goal: np.ndarray
    fallback_steps: np.ndarray
    nonfinite_steps: np.ndarray
    horizon: int

    def summary(self) -> dict[str, Any]:
        r"""Mean return, half-width :math:`1.96\sigma/\sqrt n`, goal rate (Clopper-Pearson), fallback share.

        Examples:
            >>> out = CellOutcome(np.arange(4), np.array([-1.0, -2.0, -3.0, -4.0], dtype=np.float32),
            ...                   np.array([True, True, False, True]), np.array([2, 2, 2, 2]), np.zeros(4, int), 4)
            >>> s = out.summary()
            >>> s["mean_return"], round(s["ci95"], 4), s["goal_rate"], s["fallback_share"]
            (-2.5, 1.0957, 0.75, 0.5)
        """
        returns = self.returns.astype(np.float64)
        n = returns.size
        goals = int(self.goal.sum())
        lo, hi = clopper_pearson(goals, n)
        return {
            "trials": n,
            "mean_return": float(returns.mean()),
            "ci95": published_half_width(returns),
            "goal_rate": goals / n,
            "goal_ci95": [lo, hi],
            "fallback_share": float(self.fallback_steps.sum() / (n * self.horizon)),
            "nonfinite_steps": int(self.nonfinite_steps.sum()),
        }

    def to_dict(self) -> dict[str, Any]:
        """The per-trial lists and :meth:`summary`, for a cell's JSON."""
        return {
            **self.summary(),
            "horizon": self.horizon,
            "seeds": self.seeds.tolist(),
            "returns": [float(r) for r in self.returns],
            "goal": self.goal.tolist(),
            "fallback_steps": self.fallback_steps.tolist(),
            "nonfinite_steps_per_trial": self.nonfinite_steps.tolist(),
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> CellOutcome:
        """The outcome a cell's JSON holds (:meth:`to_dict`)."""
        return cls(
            np.asarray(data["seeds"]),
            np.asarray(data["returns"], dtype=np.float32),
            np.asarray(data["goal"], dtype=bool),
            np.asarray(data["fallback_steps"]),
            np.asarray(data["nonfinite_steps_per_trial"]),
            int(data["horizon"]),
        )


def run_cell(
    task: ControlTask | str,
    policy: TensorDictModuleBase,
    *,
    acting: Literal["base", "fallback"] | None = None,
    seeds: Sequence[int] | None = None,
) -> CellOutcome:
    """Runs a policy on the task's trials (one batched env, one episode of the horizon, deterministic actions).

    A :class:`~torchrl_multicalf.MultiCALFModule` gets its primer and counts its fallback steps from
    ``use_base``; a single policy is the base or the fallback alone, as ``acting`` says.

    Args:
        task (ControlTask or str): the task.
        policy (TensorDictModuleBase): reads ``"observation"`` (and the rule's entries), writes ``"action"``.

    Keyword Args:
        acting (str, optional): for a single policy, which component it is. Defaults to ``None`` (a
            ``MultiCALFModule``).
        seeds (sequence of int, optional): the trials' seeds. Defaults to ``None`` (the published ones).

    Examples:
        >>> out = run_cell("cartpole", published_fallback("cartpole"), acting="fallback", seeds=[20260801, 20260803])
        >>> out.returns.tolist(), out.goal.tolist(), out.fallback_steps.tolist()   # the published trials
        ([-706.8967895507812, -323.3180236816406], [True, True], [1000, 1000])
    """
    task = _task(task)
    combined = isinstance(policy, MultiCALFModule)
    if combined == (acting is not None):
        raise ValueError(
            "acting names the component a single policy is ('base' or 'fallback'); give it for a single policy "
            f"and not for a MultiCALFModule; got acting={acting!r} with a {type(policy).__name__}."
        )
    env = make_trials_env(task, policy, seeds=seeds)
    with torch.no_grad(), set_exploration_type(ExplorationType.DETERMINISTIC):
        rollout = env.rollout(task.horizon, policy, break_when_any_done=False)
    env.close()
    lengths = env.base_env.lengths
    if (lengths < task.horizon).any():
        raise RuntimeError(
            f"a trial of {task.env_id} ended at step {int(lengths.min())} of the horizon {task.horizon}: the control "
            "tasks' trials run the whole horizon (no termination, truncation at the horizon)."
        )
    reward = rollout.get(("next", "reward"))[..., 0]
    returns = torch.zeros(reward.shape[0], dtype=torch.float32)
    for t in range(reward.shape[1]):  # the float32 sum, step after step
        returns = returns + reward[:, t]
    n = reward.shape[0]
    if combined:
        state = rollout.get(policy.state_key)
        fallback_steps = (~state.get("use_base")[..., 0]).sum(-1).numpy()
        nonfinite = state.get("nonfinite")[..., 0].sum(-1).numpy()
    else:
        fallback_steps = np.full(n, task.horizon if acting == "fallback" else 0)
        nonfinite = np.zeros(n, dtype=np.int64)
    return CellOutcome(
        seeds=np.asarray(env.base_env.seeds),
        returns=returns.numpy(),
        goal=rollout.get(("next", "in_goal"))[:, -1, 0].numpy(),
        fallback_steps=np.asarray(fallback_steps, dtype=np.int64),
        nonfinite_steps=np.asarray(nonfinite, dtype=np.int64),
        horizon=task.horizon,
    )
