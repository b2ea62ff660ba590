"""TD3's gradient steps (``TD3Loss``): the critic step, the delayed actor step and its target update."""

from __future__ import annotations

import contextlib
from collections.abc import Callable
from typing import Literal

import torch
from tensordict import TensorDictBase
from tensordict.nn import functional_modules
from tensordict.nn.functional_modules import _exclude_td_from_pytree
from torchrl.objectives import SoftUpdate, TD3Loss

from torchrl_multicalf.compile import compile_settings

__all__ = ["TD3Update"]

# What TorchRL's pseudo-vmap reads as torch's pytree registry inside a compiled TD3Update call: one dict, never
# mutated, so the graphs' guard on its version holds from call to call (see _OutOfPytree)
_NO_NODES: dict = {}


class _OutOfPytree:
    """TensorDicts out of torch's pytree registry for one compiled call, the registry's version fixed inside it.

    ``TD3Loss``'s pseudo-vmap enters tensordict's ``_exclude_td_from_pytree`` on every call, and Dynamo guards the
    compiled step on the version of the registry dict it pops from. Every mutation gives a dict a new version, so
    taking the TensorDicts out and putting them back around each call alone would fail that guard on the next
    call and compile again, until Dynamo's recompile limit, after which the step runs eagerly. Inside the call the
    pseudo-vmap's own exclusion is a no-op (the TensorDicts are out already), so it is pointed at an empty dict
    that nothing mutates: same behaviour, a version that holds.
    """

    def __enter__(self) -> None:
        self._exclude = _exclude_td_from_pytree()
        self._exclude.__enter__()
        if _NO_NODES:  # something wrote to it (another thread's exclusion exiting during a call): empty it, one retrace
            _NO_NODES.clear()
        self._registry = functional_modules.SUPPORTED_NODES
        functional_modules.SUPPORTED_NODES = _NO_NODES

    def __exit__(self, *exc: object) -> None:
        functional_modules.SUPPORTED_NODES = self._registry
        self._exclude.__exit__(*exc)


class TD3Update:
    r"""TD3's two gradient steps as ``scripts/train_td3.py`` runs them.

    :meth:`critic_step` runs ``TD3Loss.value_loss`` on a replay sample, its backward and the
    critic optimiser's step; :meth:`actor_step` (every ``policy_update_delay`` critic steps, as
    the caller decides) runs ``TD3Loss.actor_loss``, its backward, the actor optimiser's step
    and the target networks' ``SoftUpdate``. Both return their loss, detached.

    With ``compile=True`` each step runs under ``torch.compile`` with
    :func:`~torchrl_multicalf.compile_settings` (``fullgraph=False``: ``backward()`` and
    the fused Adam kernel run between the compiled graphs). ``compile="dynamo"`` captures both
    steps with Dynamo but runs the captured graphs with eager kernels (``backend="eager"``): the
    TensorDict plumbing of ``TD3Loss`` leaves the step, the arithmetic and the random numbers are
    eager torch's, so the updates are the eager ones bit for bit (tested), at 0.79x the eager cycle
    here. ``compile="critic"`` (``conf/td3.yaml``'s ``optim.compile_update`` default) compiles the
    critic step with inductor and captures the actor step as ``"dynamo"`` does; a full Hopper run
    with it reached the training target (``docs/results/training/summary.md``). Three things come
    with any of them:

    - ``TD3Loss`` evaluates its twin critics through TorchRL's ``_pseudo_vmap``, which takes the
      TensorDict classes out of torch's pytree registry and puts them back on every call; a
      compiled graph guards on that registry's version and would compile again on every call
      (until Dynamo's recompile limit, then run eagerly). A compiled ``TD3Update`` therefore takes
      TensorDicts out of the registry for the duration of each of its calls (and puts them back
      after, so the rest of the user's process keeps them), as tensordict's own ``CudaGraphModule``
      does, and inside the call points the pseudo-vmap's own (then redundant) exclusion at an
      empty dict that nothing mutates, so the guarded version holds: each step compiles once,
      whether eager TensorDict calls (collection) run between the steps or not (tested).
    - The lean guards (:func:`~torchrl_multicalf.policy_guard_filter`) keep those on this object
      and what it holds (loss, optimisers, target updater): changing a setting such as ``gamma``
      or a float learning rate compiles again; TD3's configs keep them constant.
    - With inductor (``True``, ``"critic"``) the graphs are compiled with inductor's
      ``fallback_random``: the target-smoothing noise is drawn by eager torch's generator, the
      same numbers as an eager run, and only the fused arithmetic differs (float rounding: after
      30 Hopper-sized cycles from the same weights and seed the largest weight difference to the
      eager update was 3e-8). ``"dynamo"`` is the eager update bit for bit.

    Why ``"critic"``: in the actor loss the critics' weights take no gradient, so AOTAutograd saves
    the 1-byte masks of their ReLUs for the backward pass instead of the activations, and on this
    project's CPU inductor's kernels that store such masks are 10-20x slower than eager torch
    (``benchmarks/bench_inductor_mask.py``: a compiled actor loss through a frozen 256x256 critic
    takes 2.2x its eager time). The critic step stores no masks. On this CPU a cycle of two critic
    steps and one actor step of the Hopper networks (256x256, batch 256) took 0.72x the eager time
    with ``"critic"`` (with the actor step still eager; captured, a further 0.94x), 0.84x with
    ``True`` and 0.79x with ``"dynamo"`` (``benchmarks/bench_td3_update.py``); on a 2-core AMD
    EPYC, 0.69x, 0.82x and 0.76x, the ratios scattering by about 0.1 between calls
    (``benchmarks/results/bench_td3_update_out_of_pytree.txt``). The first calls compile (about
    15 s with inductor, about 10 s with ``"dynamo"`` on the Xeon; 27-34 s for a cycle on the EPYC).

    Args:
        loss (TD3Loss): the loss.
        target_updater (SoftUpdate): its target updater.
        actor_optimizer (torch.optim.Optimizer): over ``loss.actor_network_params``.
        critic_optimizer (torch.optim.Optimizer): over ``loss.qvalue_network_params``.

    Keyword Args:
        compile (bool or str): ``True``: compile both steps with inductor; ``"critic"``: the critic
            step with inductor, the actor step captured with eager kernels; ``"dynamo"``: both steps
            captured with eager kernels (the eager updates bit for bit); ``False``: neither.
            Defaults to ``False``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_multicalf.agents import make_td3_actor, make_td3_loss, make_td3_qvalue
        >>> _ = torch.manual_seed(0)
        >>> spec = Bounded(-1.0, 1.0, shape=(1,))
        >>> loss, updater = make_td3_loss(make_td3_actor(3, spec, hidden_sizes=(8,)),
        ...                               make_td3_qvalue(3, 1, hidden_sizes=(8,)), spec)
        >>> update = TD3Update(loss, updater,
        ...                    torch.optim.Adam(loss.actor_network_params.flatten_keys().values()),
        ...                    torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values()))
        >>> sample = TensorDict(observation=torch.randn(8, 3), action=torch.zeros(8, 1), next=TensorDict(
        ...     observation=torch.randn(8, 3), reward=torch.ones(8, 1), done=torch.zeros(8, 1, dtype=torch.bool),
        ...     terminated=torch.zeros(8, 1, dtype=torch.bool), batch_size=[8]), batch_size=[8])
        >>> q_loss = update.critic_step(sample)
        >>> a_loss = update.actor_step(sample)
        >>> q_loss.shape, q_loss.requires_grad, a_loss.shape
        (torch.Size([]), False, torch.Size([]))
    """

    def __init__(
        self,
        loss: TD3Loss,
        target_updater: SoftUpdate,
        actor_optimizer: torch.optim.Optimizer,
        critic_optimizer: torch.optim.Optimizer,
        *,
        compile: bool | Literal["critic", "dynamo"] = False,
    ) -> None:
        if not isinstance(loss, TD3Loss):
            raise TypeError(f"TD3Update: loss must be a TD3Loss; got {type(loss).__name__}.")
        if not isinstance(target_updater, SoftUpdate):
            raise TypeError(f"TD3Update: target_updater must be a SoftUpdate; got {type(target_updater).__name__}.")
        for name, opt in (("actor_optimizer", actor_optimizer), ("critic_optimizer", critic_optimizer)):
            if not isinstance(opt, torch.optim.Optimizer):
                raise TypeError(f"TD3Update: {name} must be a torch.optim.Optimizer; got {type(opt).__name__}.")
        if not isinstance(compile, (bool, str)):
            raise TypeError(f"TD3Update: compile must be True, False, 'critic' or 'dynamo'; got {compile!r}.")
        if isinstance(compile, str) and compile not in ("critic", "dynamo"):
            raise ValueError(f"TD3Update: compile must be True, False, 'critic' or 'dynamo'; got {compile!r}.")
        self.loss = loss
        self.target_updater = target_updater
        self.actor_optimizer = actor_optimizer
        self.critic_optimizer = critic_optimizer
        self._critic, self._actor = self._eager_critic_step, self._eager_actor_step
        # compiled calls run with TensorDicts out of torch's pytree registry, for the call only (class docstring)
        self._scope: Callable[[], contextlib.AbstractContextManager] = (
            _OutOfPytree if compile else contextlib.nullcontext
        )
        if compile:
            # fallback_random: inductor's graphs draw their random numbers with eager torch's generator (the
            # target-smoothing noise), so a compiled run follows the eager run's random path (see the docstring)
            inductor = compile_settings(fullgraph=False, options={"fallback_random": True})
            captured = compile_settings(fullgraph=False, backend="eager")  # Dynamo's capture, eager kernels
            critic = inductor if compile in (True, "critic") else captured
            actor = inductor if compile is True else captured
            self._critic = torch.compile(self._eager_critic_step, **critic)
            self._actor = torch.compile(self._eager_actor_step, **actor)

    def _eager_critic_step(self, sample: TensorDictBase) -> torch.Tensor:
        q_loss, _ = self.loss.value_loss(sample)
        q_loss.backward()
        self.critic_optimizer.step()
        self.critic_optimizer.zero_grad(set_to_none=True)
        return q_loss.detach()

    def _eager_actor_step(self, sample: TensorDictBase) -> torch.Tensor:
        a_loss, _ = self.loss.actor_loss(sample)
        a_loss.backward()
        self.actor_optimizer.step()
        self.actor_optimizer.zero_grad(set_to_none=True)
        self.target_updater.step()
        return a_loss.detach()

    def critic_step(self, sample: TensorDictBase) -> torch.Tensor:
        """One critic update on ``sample``; returns the critic loss (detached)."""
        with self._scope():
            return self._critic(sample)

    def actor_step(self, sample: TensorDictBase) -> torch.Tensor:
        """One actor update on ``sample`` and the target networks' soft update; returns the actor loss (detached)."""
        with self._scope():
            return self._actor(sample)
