"""A deployable Multi-CALF policy: one step as a pure function with explicit state, via ``torch.export``."""

from __future__ import annotations

import os
from pathlib import Path

import torch
from tensordict import TensorDict
from tensordict.utils import NestedKey, unravel_key
from torch import nn
from torchrl.envs import ExplorationType, set_exploration_type

from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.modules.multicalf_module import MultiCALFModule
from torchrl_multicalf.modules.rule import MultiCALFRule

__all__ = ["MultiCALFStepFunction", "export_policy"]


class MultiCALFStepFunction(nn.Module):
    """One Multi-CALF step on plain tensors.

    ``(observation, is_init, uniform, *state) -> (action, use_base, *next_state)``; for a policy with the goal
    lock (``goal_key``), ``(observation, is_init, uniform, in_goal, *state)``, ``in_goal`` the bool ``[*batch, 1]``
    flag the module reads from ``goal_key``.

    The state tensors are the rule's ``state_keys`` in that order
    (:data:`~torchrl_multicalf.keys.STATE_KEYS`, then ``commit_left`` and ``commit_choice`` with ``commit > 1``), each
    ``[*batch, 1]`` (``step``, ``base_count`` and ``episode_key`` int64; ``v_dagger_base`` and ``value_base_init``
    ``[*batch, K]`` for a policy with K base candidates). The coins ``uniform`` are an input, so the
    caller owns the randomness (a ``torch.Generator`` cannot be exported); ``episode_key`` is computed from the
    observation at an episode's first step as the module does (with ``seed=`` coins keyed by the observation), and
    :func:`~torchrl_multicalf.modules.rule.counter_coins` of it and ``step`` gives the module's coins. This is what
    :func:`~torchrl_multicalf.export_policy` traces; it reuses the policy's own branches and rule.

    Args:
        policy (MultiCALFModule): the policy to wrap.

    Keyword Args:
        observation_key (NestedKey): the one observation entry the branches read. Defaults to
            ``"observation"``.

    Examples:
        >>> from torchrl_multicalf.testing import ConstantActor, LinearValue
        >>> policy = MultiCALFModule(ConstantActor([1.0]), LinearValue([1.0, 0.0]),
        ...                          ConstantActor([-1.0]), LinearValue([0.0, 0.0]))
        >>> step = MultiCALFStepFunction(policy)
        >>> state = [torch.zeros(2, 1), torch.zeros(2, 1), torch.zeros(2, 1, dtype=torch.int64),
        ...          torch.zeros(2, 1, dtype=torch.int64), torch.zeros(2, 1), torch.zeros(2, 1, dtype=torch.int64)]
        >>> out = step(torch.ones(2, 2), torch.ones(2, 1, dtype=torch.bool), torch.zeros(2, 1), *state)
        >>> len(out), out[0].flatten().tolist(), out[4].flatten().tolist()  # action, ..., next step
        (8, [-1.0, -1.0], [1, 1])
    """

    def __init__(self, policy: MultiCALFModule, *, observation_key: NestedKey = "observation") -> None:
        super().__init__()
        if not isinstance(policy, MultiCALFModule):
            raise TypeError(f"policy must be a MultiCALFModule; got {type(policy).__name__}.")
        observation_key = unravel_key(observation_key)
        reads = {unravel_key(k) for b in (*policy._bases, policy._alt) for k in b.in_keys}
        if reads != {observation_key}:
            raise ValueError(
                f"export needs branches that read one observation entry {observation_key!r}; these read "
                f"{sorted(map(str, reads))}. Pass observation_key=, or wrap the branches so they read one key."
            )
        self.goal_lock = policy.goal_key is not None
        self.policy = policy
        self.observation_key = observation_key
        # the policy's own options object (not a copy of its fields), writing only use_base
        self.rule = MultiCALFRule(
            policy.rule.options,
            num_bases=policy.rule.num_bases,
            diagnostics=("use_base",),
            owner="MultiCALFStepFunction",
        )

    def forward(self, observation: torch.Tensor, is_init: torch.Tensor, uniform: torch.Tensor, *state: torch.Tensor):
        in_goal = None
        if self.goal_lock:
            in_goal, state = state[0], state[1:]
        batch = observation.shape[:-1]
        td = TensorDict({self.observation_key: observation}, batch_size=batch)
        action_base, value_base, action_alt, value_alt = self.policy.branches(td, batch_shape=batch)
        value_at_alt = self.policy.values_at(td, action_alt) if self.rule.needs_value_at_alt else None
        state_td = TensorDict(dict(zip(self.rule.state_keys, state, strict=True)), batch_size=batch)
        action, diagnostics, next_state = self.rule(
            action_base,
            action_alt,
            value_base,
            value_alt,
            is_init,
            state_td,
            uniform=uniform,
            value_base_at_alt=value_at_alt,
            in_goal=in_goal,
            observation=observation if self.rule.keys_by_observation else None,
        )
        return (action, diagnostics["use_base"], *[next_state.get(name).clone() for name in self.rule.state_keys])


def _example_inputs(observation: torch.Tensor, step: MultiCALFStepFunction) -> tuple[torch.Tensor, ...]:
    # one tensor per input: export ties aliased example inputs together
    shape = (*observation.shape[:-1], 1)
    zero = step.rule.zero_state(observation.shape[:-1], dtype=observation.dtype)
    state = [zero.get(name) for name in step.rule.state_keys]
    if step.goal_lock:
        state.insert(0, torch.zeros(shape, dtype=torch.bool))
    observation = observation.detach().clone(memory_format=torch.contiguous_format)
    return (observation, torch.ones(shape, dtype=torch.bool), torch.zeros(shape, dtype=observation.dtype), *state)


def export_policy(
    policy: MultiCALFModule,
    example_observation: torch.Tensor,
    path: str | os.PathLike,
    *,
    exploration_type: ExplorationType = ExplorationType.DETERMINISTIC,
    observation_key: NestedKey = "observation",
    aoti_package_path: str | os.PathLike | None = None,
) -> Path:
    """Writes one Multi-CALF policy step as a ``torch.export`` program (``.pt2``).

    The program is a pure function with explicit state: inputs ``(observation, is_init, uniform,
    *state)`` (``in_goal`` after ``uniform`` for a policy with ``goal_key``), outputs ``(action, use_base,
    *next_state)``, the state in
    rule's ``state_keys`` order (see
    :class:`~torchrl_multicalf.export.MultiCALFStepFunction`). Load it with
    ``torch.export.load(path).module()`` in a process that imports only ``torch``; feed the next
    state back at each step, ``is_init=True`` at an episode's first step, and coins ``uniform``
    drawn from ``[0, 1)``. The batch size is fixed to the example's.

    The trace freezes the exploration type: export under the one you deploy with (the default,
    ``DETERMINISTIC``, takes each actor's mode). With ``aoti_package_path`` the program is also
    compiled ahead of time by AOTInductor (``torch._inductor.aoti_compile_and_package``; needs a
    C++ compiler, 10-30 s on a CPU): load that with ``torch._inductor.aoti_load_package(path)``
    from Python, or from C++ with ``torch::inductor::AOTIModelPackageLoader``.

    Args:
        policy (MultiCALFModule): the policy.
        example_observation (torch.Tensor): an observation batch ``[*batch, obs_dim]``.
        path (path-like): the ``.pt2`` file to write (written atomically).

    Keyword Args:
        exploration_type (ExplorationType): the exploration type to trace under. Defaults to
            ``DETERMINISTIC``.
        observation_key (NestedKey): the observation entry. Defaults to ``"observation"``.
        aoti_package_path (path-like, optional): also write an AOTInductor package there.
            Defaults to ``None``.

    Returns:
        The path of the exported program.

    Examples:
        >>> import tempfile, os
        >>> from torchrl_multicalf.testing import ConstantActor, LinearValue
        >>> policy = MultiCALFModule(ConstantActor([1.0]), LinearValue([1.0, 0.0]),
        ...                          ConstantActor([-1.0]), LinearValue([0.0, 0.0]))
        >>> path = export_policy(policy, torch.zeros(2, 2), os.path.join(tempfile.mkdtemp(), "step.pt2"))
        >>> step = torch.export.load(path).module()
        >>> state = [torch.zeros(2, 1), torch.zeros(2, 1), torch.zeros(2, 1, dtype=torch.int64),
        ...          torch.zeros(2, 1, dtype=torch.int64), torch.zeros(2, 1), torch.zeros(2, 1, dtype=torch.int64)]
        >>> action, use_base, *next_state = step(torch.ones(2, 2), torch.ones(2, 1, dtype=torch.bool),
        ...                                      torch.zeros(2, 1), *state)
        >>> action.flatten().tolist(), next_state[2].flatten().tolist()
        ([-1.0, -1.0], [1, 1])
    """
    step = MultiCALFStepFunction(policy, observation_key=observation_key).eval()
    inputs = _example_inputs(example_observation, step)
    with set_exploration_type(exploration_type), torch.no_grad():
        program = torch.export.export(step, inputs, strict=False)
    path = atomic_write(path, lambda f: torch.export.save(program, f))
    if aoti_package_path is not None:
        from torch._inductor import aoti_compile_and_package

        aoti_compile_and_package(program, package_path=str(aoti_package_path))
    return path
