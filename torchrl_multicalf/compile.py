"""Compiling a Multi-CALF policy: ``torch.compile`` with the guards a policy step needs, and no more."""

from __future__ import annotations

import enum
import functools
import warnings
from collections.abc import Sequence
from typing import Any, cast

import torch
from torch import nn

__all__ = ["compile_policy", "compile_settings", "filter_sees_the_compiled_object", "policy_guard_filter"]

# Guard kinds kept whatever they guard: the global autograd / device / determinism state, the
# dynamic-shape relations of a dynamic graph, and aliasing between inputs.
_GLOBAL_KINDS = frozenset(
    {
        "GLOBAL_STATE",
        "GRAD_MODE",
        "DEFAULT_DEVICE",
        "DETERMINISTIC_ALGORITHMS",
        "TORCH_FUNCTION_STATE",
        "TORCH_FUNCTION_MODE_STACK",
        "AUTOGRAD_SAVED_TENSORS_HOOKS",
        "SHAPE_ENV",
        "DUPLICATE_INPUT",
        "NO_TENSOR_ALIASING",
    }
)


def _on_the_compiled_object(name: str) -> bool:
    # Dynamo names a guard by its source; the compiled module (or the bound method's object) is the local ``self``
    return any(name == root or name.startswith((f"{root}.", f"{root}[")) for root in ("self", "L['self']"))


def policy_guard_filter(guard_entries: Sequence[Any]) -> list[bool]:
    r"""A ``guard_filter_fn`` for ``torch.compile`` that keeps the guards a policy step depends on.

    A compiled :class:`~torchrl_multicalf.MultiCALFModule` carries about 2,000 Dynamo guards, and
    checking them every call costs more than the compiled graph itself on a CPU at batch 1
    (``docs/benchmarks.md``). Most of them are on things that no policy instance owns: the
    ``TensorDict`` classes and the input ``TensorDict``'s Python internals, module-level globals
    and class dictionaries (method lookups). This filter keeps:

    - every guard on the compiled object itself (``self``: its Python attributes, sub-modules,
      their types and hooks): a second policy of the same class, or this one after a change of
      ``nu``, the relax schedule, the keys, the diagnostics or a sub-module, compiles its own
      graph instead of running one traced for other settings;
    - every ``TENSOR_MATCH`` (dtype, device, shape and strides of each input entry, parameter and
      buffer), so a new batch shape, dtype or device compiles again;
    - the global state (grad mode, default device, deterministic algorithms, torch-function
      modes, saved-tensor hooks), dynamic-shape relations and input aliasing;
    - the exploration type (tensordict's interaction type, read by the actors' distributions):
      switching between ``DETERMINISTIC`` and ``RANDOM`` compiles again, as without the filter.

    Dynamo's guard names are not a public API: :func:`compile_settings` checks once per process
    that this filter recognises them
    (:func:`~torchrl_multicalf.compile.filter_sees_the_compiled_object`) and otherwise keeps all of
    Dynamo's guards, with a warning, rather than none on the policy.

    It drops the guards on the ``TensorDict`` classes and on the Python internals of the input
    ``TensorDict`` (its tensors stay guarded), on module-level globals and on class dictionaries.
    What that means for a user: patching a class or a module global of the policy's code after
    the first call is not seen (nothing in this package does that). Parameter *values* are read
    at every call (weight updates such as ``load_state_dict`` or a collector's weight sync are
    seen).

    Args:
        guard_entries (sequence of torch._dynamo.types.GuardFilterEntry): what ``torch.compile``
            passes to a ``guard_filter_fn``.

    Returns:
        one ``bool`` per entry: ``True`` to keep the guard.

    Examples:
        >>> from types import SimpleNamespace as Entry
        >>> policy_guard_filter([
        ...     Entry(guard_type="TENSOR_MATCH", name="tensordict._tensordict['observation']", value=None),
        ...     Entry(guard_type="GRAD_MODE", name="", value=None),
        ...     Entry(guard_type="CONSTANT_MATCH", name="self._modules['rule'].nu", value=0.01),
        ...     Entry(guard_type="NOT_PRESENT_IN_GENERIC_DICT", name="tensordict", value=None),
        ...     Entry(guard_type="CLOSURE_MATCH", name="G['TensorDict'].get", value=None),
        ...     Entry(guard_type="ID_MATCH", name="G['probabilistic']._interaction_type._mode", value=None),
        ... ])
        [True, True, True, False, False, True]
    """
    return [
        entry.guard_type == "TENSOR_MATCH"
        or entry.guard_type in _GLOBAL_KINDS
        or _on_the_compiled_object(entry.name)
        or "interaction_type" in entry.name
        or isinstance(entry.value, enum.Enum)
        for entry in guard_entries
    ]


class _Probe(nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.scale = 2.0

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.scale


@functools.cache
def filter_sees_the_compiled_object() -> bool:
    """Whether :func:`~torchrl_multicalf.policy_guard_filter` recognises this torch's guards on a compiled module.

    Compiles a two-line module once per process (Dynamo's capture with eager kernels, well under a second) and
    checks that some of its guards are named as on ``self``. Dynamo's guard names are not a public API: where they
    differ, the filter would keep no guard on a policy, so :func:`~torchrl_multicalf.compile_settings`
    falls back to all of Dynamo's guards (with a warning) instead.
    """
    seen: list[Any] = []

    def record(entries: Sequence[Any]) -> list[bool]:
        seen.extend(entries)
        return [True] * len(entries)

    torch.compile(_Probe(), backend="eager", fullgraph=True, options={"guard_filter_fn": record})(torch.ones(1))
    return any(_on_the_compiled_object(entry.name) for entry in seen)


def compile_policy(policy: nn.Module, *, lean_guards: bool = True, **compile_kwargs: Any) -> nn.Module:
    r"""``torch.compile(policy, fullgraph=True, dynamic=False)``, with :func:`policy_guard_filter` by default.

    The one-line way to compile a Multi-CALF policy (or any TorchRL policy built from TensorDict
    modules) for collection. ``fullgraph=True`` makes a graph break an error instead of a silent
    slowdown; ``dynamic=False`` compiles one static graph per batch shape (a collector's batch
    shape is fixed). On a CPU it needs a C++ compiler (gcc), costs 5-25 s on the first call, and
    compiles again for each new batch shape and exploration type. In a rollout the second call
    traces once more (the first step's input lacks the diagnostics the policy writes; 2.3 s for the
    Hopper pair here, inductor's graph cache serving the same kernels), and every later call runs.

    With ``lean_guards=True`` (the default) the compiled policy checks only the guards of
    :func:`policy_guard_filter` on each call (about 850 of the Hopper pair's 1,970: those on the
    policy itself, its input tensors and the global state), and inductor launches the graph from
    C++: at batch 1 that takes the compiled Hopper pair from 2.2-2.4x the time of its four bare
    eager networks to about 1.3x on an Intel Xeon and 0.84-0.90x on an AMD EPYC, where eager calls
    cost more (``docs/benchmarks.md``). What it gives up:
    patching a class or module global of the policy's code after the first call is not seen (see
    :func:`policy_guard_filter`). ``lean_guards=False`` is plain ``torch.compile`` with all of
    Dynamo's guards.

    The same settings inside a TorchRL collector (each worker of a multi-process collector
    compiles its own copy): ``Collector(env, policy, compile_policy=compile_settings())``.

    **Many compiled policies in one process.** Dynamo keeps the graphs of every instance of a class
    on that class's ``forward``, and its ``recompile_limit`` (8 by default) counts them together:
    policies with the same settings and shapes share a graph (each reads its own weights), but each
    different setting (``nu``, the schedule, the diagnostics, ...) adds its own entries, two per
    policy in a rollout (the first step's input lacks the entries the policy writes). With
    ``fullgraph=True`` the ninth entry raises ``FailOnRecompileLimitHit``: a sweep over settings in
    one process (a notebook, Hydra's basic launcher) should raise
    ``torch._dynamo.config.recompile_limit`` (a process-wide setting, left to the caller).

    Args:
        policy (nn.Module): the policy, e.g. a :class:`~torchrl_multicalf.MultiCALFModule`.

    Keyword Args:
        lean_guards (bool): use :func:`policy_guard_filter`. Defaults to ``True``.
        **compile_kwargs: passed to ``torch.compile`` (they override ``fullgraph`` and
            ``dynamic``; an ``options`` dict is merged with the guard filter).

    Examples:
        >>> from torchrl.envs import Compose, InitTracker, TransformedEnv
        >>> from torchrl_multicalf import MultiCALFModule
        >>> from torchrl_multicalf.testing import ConstantActor, LinearValue, MockEnv
        >>> policy = MultiCALFModule(ConstantActor([1.0]), LinearValue([1.0, 0.0]),
        ...                          ConstantActor([-1.0]), LinearValue([0.0, 0.0]), seed=0)
        >>> env = TransformedEnv(MockEnv([3, 5]), Compose(InitTracker(), policy.make_tensordict_primer()))
        >>> compiled = compile_policy(policy)  # compiles on its first call
        >>> ro = env.rollout(4, compiled, break_when_any_done=False)
        >>> torch.equal(ro["action"], env.rollout(4, policy, break_when_any_done=False)["action"])
        True
    """
    if not isinstance(policy, nn.Module):
        raise TypeError(f"compile_policy: policy must be an nn.Module; got {type(policy).__name__}.")
    for module in policy.modules():
        if getattr(getattr(module, "options", None), "generator", None) is not None:
            raise ValueError(
                "compile_policy: the policy draws its coins from a torch.Generator (generator=), which cannot be "
                "compiled (Dynamo cannot trace a Generator argument); build it with seed= (counter-based coins, "
                "the same decisions compiled or not) or neither (the global RNG)."
            )
    settings = compile_settings(lean_guards=lean_guards, **compile_kwargs)
    return cast(nn.Module, torch.compile(policy, **settings))  # an OptimizedModule


def compile_settings(*, lean_guards: bool = True, **compile_kwargs: Any) -> dict[str, Any]:
    """The ``torch.compile`` keyword arguments of :func:`compile_policy`, for ``Collector(..., compile_policy=...)``.

    Keyword Args:
        lean_guards (bool): add :func:`policy_guard_filter` as ``options["guard_filter_fn"]``, and
            with the inductor backend two inductor options: ``size_asserts=False`` (the input sizes and
            strides are checked once, by the kept tensor guards, instead of twice) and
            ``cpp_wrapper=True`` (the graph's kernels are launched from generated C++ instead of
            generated Python: 20-30 us less per Hopper policy step on this project's CPU, the same
            outputs; ``docs/benchmarks.md``). Defaults to ``True``.
        **compile_kwargs: more ``torch.compile`` arguments; they override ``fullgraph=True`` and
            ``dynamic=False``, and an ``options`` dict is merged with the guard filter.

    Examples:
        >>> settings = compile_settings()
        >>> settings["fullgraph"], settings["dynamic"], settings["options"]["guard_filter_fn"].__name__
        (True, False, 'policy_guard_filter')
        >>> settings["options"]["size_asserts"], settings["options"]["cpp_wrapper"]
        (False, True)
        >>> sorted(compile_settings(backend="eager")["options"])  # Dynamo's capture, eager kernels
        ['guard_filter_fn']
        >>> compile_settings(lean_guards=False, mode="max-autotune")
        {'fullgraph': True, 'dynamic': False, 'mode': 'max-autotune'}
    """
    options = dict(compile_kwargs.pop("options", None) or {})
    if lean_guards and not filter_sees_the_compiled_object():
        # Dynamo names its guards differently on this torch: the filter would keep none on the policy and two
        # policies of one class would share a graph (one running the other's settings); keep every guard instead
        warnings.warn(
            f"compile_settings: policy_guard_filter does not recognise Dynamo's guard names on torch "
            f"{torch.__version__}; compiling with all of Dynamo's guards (correct, slower per call). "
            "Pass lean_guards=False to do so without this warning.",
            RuntimeWarning,
            stacklevel=2,
        )
        lean_guards = False
    if lean_guards:
        if "guard_filter_fn" in options:
            raise ValueError(
                "compile_settings: options['guard_filter_fn'] was given with lean_guards=True; "
                "pass lean_guards=False to use your own filter."
            )
        options["guard_filter_fn"] = policy_guard_filter
        if compile_kwargs.get("backend", "inductor") == "inductor":
            # inductor re-checks every input's sizes and strides inside the graph; the TENSOR_MATCH guards kept by
            # the filter already check them before the graph runs (an inductor option: other backends get none)
            options.setdefault("size_asserts", False)
            # the wrapper that launches the graph's kernels in C++, not Python: less per-call overhead on small graphs
            options.setdefault("cpp_wrapper", True)
    settings: dict[str, Any] = {"fullgraph": True, "dynamic": False, **compile_kwargs}
    if options:
        settings["options"] = options
    return settings
