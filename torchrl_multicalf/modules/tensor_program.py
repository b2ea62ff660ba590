"""A branch of TensorDict modules replayed on plain tensors: the fast path of the Multi-CALF policy.

A ``TensorDictModule`` call spends most of its time on the tensordict, not the network: on a small
MLP at batch 1 the module costs several times the bare ``nn.Module``. :class:`TensorProgram`
reads a module tree once, at construction, as an ordered list of steps ``(function, in_keys,
out_keys)`` and replays it on a ``dict`` of tensors. It produces the same tensors as the modules
(the tests compare them exactly) and declines, with a reason, any module whose behaviour it does
not reproduce.

Supported: :class:`~tensordict.nn.TensorDictSequential` (and
:class:`~tensordict.nn.ProbabilisticTensorDictSequential`) without ``partial_tolerant``; plain
:class:`~tensordict.nn.TensorDictModule` leaves (``ValueOperator``, ``SafeModule`` without
``safe=True``, ...); :class:`~torchrl.modules.TanhModule`;
:class:`~tensordict.nn.ProbabilisticTensorDictModule` (also ``SafeProbabilisticModule``) under a
``DETERMINISTIC``, ``MODE`` or ``MEAN`` interaction type; and any
:class:`~tensordict.nn.TensorDictModuleBase` that defines ``tensor_forward(*inputs)``, the
tensor-level twin of its ``forward`` (this package's critics and controllers do). Modules with
forward hooks are declined, since a hook may change what the module writes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import torch
from tensordict import TensorDictBase
from tensordict.nn import (
    CompositeDistribution,
    InteractionType,
    ProbabilisticTensorDictModule,
    ProbabilisticTensorDictSequential,
    TensorDictModule,
    TensorDictModuleBase,
    TensorDictSequential,
    skip_existing,
)
from tensordict.nn.probabilistic import interaction_type, set_interaction_type
from tensordict.utils import NestedKey, unravel_key
from torchrl.modules import SafeProbabilisticModule, TanhModule, TanhNormal

try:  # TorchRL's safe tanh, used by TanhNormal's transform; without it the shortcut below is off
    from torchrl.modules.distributions.utils import safetanh_noeps
except ImportError:  # pragma: no cover - present throughout torchrl 0.14
    safetanh_noeps = None

__all__ = ["TensorProgram", "UnsupportedModule"]

_NO_SAMPLING = (InteractionType.DETERMINISTIC, InteractionType.MODE, InteractionType.MEAN)


class UnsupportedModule(Exception):
    """Raised by :meth:`TensorProgram.compile` for a module it cannot replay on tensors."""


def _has_hooks(module) -> bool:
    return isinstance(module, torch.nn.Module) and bool(module._forward_hooks or module._forward_pre_hooks)


def _defining_class(cls: type, name: str) -> type | None:
    return next((c for c in cls.__mro__ if name in c.__dict__), None)


def _require_forward(module, *known: type) -> None:
    """Declines a subclass whose own ``forward`` the program would silently skip."""
    forward = _defining_class(type(module), "forward")
    if forward not in known:
        where = forward.__qualname__ if forward is not None else "?"
        raise UnsupportedModule(f"{type(module).__name__} overrides forward ({where}.forward)")


def _keys(keys: Sequence[NestedKey]) -> list[NestedKey]:
    return [unravel_key(k) for k in keys]


class _TanhStep:
    """:class:`~torchrl.modules.TanhModule`'s squashing and rescaling, reading its bounds at call time."""

    def __init__(self, module: TanhModule) -> None:
        self.module = module
        self.names = [k if isinstance(k, str) else "_".join(k) for k in module.out_keys]

    def __call__(self, *features: torch.Tensor) -> tuple[torch.Tensor, ...]:
        m, out = self.module, []
        for feature, name in zip(features, self.names, strict=True):
            feature = feature.tanh()
            if m.clamp:
                eps = torch.finfo(feature.dtype).resolution
                feature = feature.clamp(-1 + eps, 1 - eps)
            if m.non_trivial:
                low, high = getattr(m, f"{name}_low"), getattr(m, f"{name}_high")
                feature = low + (high - low) * (feature + 1) / 2
            out.append(feature)
        return tuple(out)


class _DistributionStep:
    """A distribution module's deterministic output (``RANDOM`` is left to the module)."""

    def __init__(self, module: ProbabilisticTensorDictModule) -> None:
        name = type(module).__name__
        if getattr(module, "num_samples", None) is not None:
            raise UnsupportedModule(f"{name} with num_samples={module.num_samples}")
        if getattr(module, "_generator", None) is not None or getattr(module, "generator", None) is not None:
            raise UnsupportedModule(f"{name} with its own generator")
        self.module = module
        self.dist_keys = [k[-1] if isinstance(k, tuple) else k for k in module.dist_keys]

    def __call__(self, *params: torch.Tensor) -> torch.Tensor:
        m = self.module
        mode = interaction_type() or m.default_interaction_type
        if mode not in _NO_SAMPLING:
            raise _NeedsSampling
        dist = m.distribution_class(**dict(zip(self.dist_keys, params, strict=True)), **m.distribution_kwargs)
        return m._dist_sample(dist, interaction_type=mode)


class _TanhNormalDeterministic(_DistributionStep):
    """TorchRL's ``TanhNormal`` deterministic sample without building the distribution.

    ``TanhNormal.deterministic_sample`` is its transforms applied to ``loc``: TorchRL's safe
    tanh, then the affine map onto ``[low, high]``. Building the distribution at every step costs
    more than the rest of a small actor; this computes the same tensor with the same kernels. It
    is used only for the plain ``TanhNormal(low, high, tanh_loc=False)`` and only after a probe at
    construction matched the real distribution bit for bit; under ``RANDOM`` the module samples.
    The affine map's centre and half-width (``None`` where the bounds are ``[-1, 1]``) are computed
    once per device, as ``TanhNormal`` computes them at each construction.
    """

    _KWARGS = {"low", "high", "tanh_loc", "safe_tanh"}

    def __init__(self, module: ProbabilisticTensorDictModule) -> None:
        super().__init__(module)
        self._affine: dict[torch.device, tuple[torch.Tensor, torch.Tensor] | None] = {}

    def _affine_on(self, device: torch.device) -> tuple[torch.Tensor, torch.Tensor] | None:
        if device not in self._affine:
            kwargs = self.module.distribution_kwargs
            low = torch.as_tensor(kwargs.get("low", -1.0), device=device)
            high = torch.as_tensor(kwargs.get("high", 1.0), device=device)
            rescale = bool((high != 1.0).any() or (low != -1.0).any())
            self._affine[device] = ((high + low) / 2, (high - low) / 2) if rescale else None
        return self._affine[device]

    @classmethod
    def applies(cls, module: ProbabilisticTensorDictModule) -> bool:
        kwargs = dict(module.distribution_kwargs)
        if safetanh_noeps is None or module.distribution_class is not TanhNormal or not set(kwargs) <= cls._KWARGS:
            return False
        if (
            kwargs.get("tanh_loc", False)
            or not kwargs.get("safe_tanh", True)
            or list(module.dist_keys) != ["loc", "scale"]
        ):
            return False
        step = cls(module)
        low = torch.as_tensor(kwargs.get("low", -1.0))
        loc = torch.cat([torch.linspace(-30.0, 30.0, 301), torch.tensor([0.0, -0.0, 1e-8, -1e-8])])
        loc = loc.reshape(-1, *([1] * low.dim())).expand(-1, *low.shape).to(low.dtype)
        with set_interaction_type(InteractionType.DETERMINISTIC):
            expected = TanhNormal(loc, torch.ones_like(loc), **kwargs).deterministic_sample
            return torch.equal(step(loc, torch.ones_like(loc)), expected)

    def __call__(self, *params: torch.Tensor) -> torch.Tensor:
        loc, scale = params
        m = self.module
        if (interaction_type() or m.default_interaction_type) is not InteractionType.DETERMINISTIC:
            return super().__call__(loc, scale)
        action = safetanh_noeps(loc)
        affine = self._affine_on(loc.device)
        return action if affine is None else affine[0] + affine[1] * action


class _ModuleStep:
    """A plain ``TensorDictModule`` leaf: its ``nn.Module`` on the input tensors."""

    def __init__(self, module: TensorDictModule) -> None:
        self.module = module

    def __call__(self, *inputs: torch.Tensor):
        out = self.module.module(*inputs)
        if isinstance(out, (dict, TensorDictBase)):  # as TensorDictModule reads a mapping: by out_key
            return tuple(out[k] for k in self.module.out_keys)
        return out


class _NeedsSampling(Exception):
    """The interaction type asks a distribution to sample: the tensordict path does that."""


class TensorProgram:
    """A module tree compiled to ``(function, in_keys, out_keys)`` steps over a dict of tensors.

    Args:
        steps (list): ``(function, in_keys, out_keys)`` triples, run in order.

    Use :meth:`compile` to build one from modules. :attr:`in_keys` are the keys the program reads
    before it writes them; calling it returns the dict of every key read or written.

    Examples:
        >>> from torchrl_multicalf.testing import ConstantActor, LinearValue
        >>> actor = ConstantActor([0.5])
        >>> value = LinearValue([1.0, 2.0], in_keys=["action", "observation"], out_key="state_action_value")
        >>> program = TensorProgram.compile(actor, value)
        >>> program.in_keys
        ['observation']
        >>> out = program({"observation": torch.tensor([[3.0]])})
        >>> out["action"].tolist(), out["state_action_value"].tolist()
        ([[0.5]], [[6.5]])
    """

    def __init__(self, steps: list[tuple[Callable, list[NestedKey], list[NestedKey]]]) -> None:
        self.steps = steps
        produced: set = set()
        in_keys: list = []
        for _, reads, writes in steps:
            in_keys += [k for k in reads if k not in produced and k not in in_keys]
            produced.update(writes)
        self.in_keys = in_keys

    @classmethod
    def compile(cls, *modules: TensorDictModuleBase) -> TensorProgram:
        """Compiles ``modules`` (run one after the other) into a program.

        Raises:
            UnsupportedModule: naming the first module whose behaviour the program would not
                reproduce, and why.
        """
        steps: list = []
        for module in modules:
            cls._append(module, steps)
        return cls(steps)

    @classmethod
    def _append(cls, module: TensorDictModuleBase, steps: list) -> None:
        name = type(module).__name__
        if _has_hooks(module):
            raise UnsupportedModule(f"{name} has forward hooks")
        twin = _defining_class(type(module), "tensor_forward")
        if twin is not None:
            forward = _defining_class(type(module), "forward")
            if forward is None or not issubclass(twin, forward):
                # a subclass changed forward and inherited the parent's tensor_forward: it would be wrong
                raise UnsupportedModule(f"{name} overrides forward but not tensor_forward")
            steps.append((module.tensor_forward, _keys(module.in_keys), _keys(module.out_keys)))
        elif isinstance(module, TensorDictSequential):
            _require_forward(module, TensorDictSequential, ProbabilisticTensorDictSequential)
            if module.partial_tolerant:
                raise UnsupportedModule(f"{name} with partial_tolerant=True")
            if getattr(module, "return_composite", False):
                raise UnsupportedModule(f"{name} with return_composite=True")
            for sub in module.module:
                cls._append(sub, steps)
        elif isinstance(module, TanhModule):
            _require_forward(module, TanhModule)
            steps.append((_TanhStep(module), _keys(module.in_keys), _keys(module.out_keys)))
        elif isinstance(module, ProbabilisticTensorDictModule):
            _require_forward(module, ProbabilisticTensorDictModule, SafeProbabilisticModule)
            if isinstance(module.distribution_class, type) and issubclass(
                module.distribution_class, CompositeDistribution
            ):
                raise UnsupportedModule(f"{name} with a CompositeDistribution")
            step = _TanhNormalDeterministic(module) if _TanhNormalDeterministic.applies(module) else None
            steps.append((step or _DistributionStep(module), _keys(module.in_keys), _keys(module.dist_sample_keys)))
        elif isinstance(module, TensorDictModule):
            _require_forward(module, TensorDictModule)
            if type(module)._call_module is not TensorDictModule._call_module:
                raise UnsupportedModule(f"{name} overrides _call_module")
            if module._kwargs is not None or module.method is not None or module.method_kwargs:
                raise UnsupportedModule(f"{name} with keyword inputs or a method")
            if getattr(module, "_get_kwargs", None):
                raise UnsupportedModule(f"{name} with get_kwargs")
            if _has_hooks(module.module):
                raise UnsupportedModule(f"{name} wraps an nn.Module with forward hooks")
            steps.append((_ModuleStep(module), _keys(module.in_keys), _keys(module.out_keys)))
        else:
            raise UnsupportedModule(f"{name} has no tensor-level equivalent (define tensor_forward(*inputs))")

    def __call__(self, values: dict) -> dict:
        """Runs the steps on ``values`` (``{key: tensor}``, updated in place and returned).

        Raises:
            RuntimeError: where the caller should use the modules instead: a distribution would
                sample (``RANDOM`` interaction type) or TensorDict's ``skip_existing`` is on.
        """
        out = self.try_call(values)
        if out is None:
            raise RuntimeError(
                "TensorProgram cannot run here: a distribution would sample (RANDOM interaction type) or "
                "set_skip_existing(True) is on; call the modules instead."
            )
        return out

    def try_call(self, values: dict) -> dict | None:
        """:meth:`__call__`, or ``None`` where the modules must run instead (see there)."""
        if skip_existing():
            return None
        try:
            for fn, reads, writes in self.steps:
                out = fn(*[values[k] for k in reads])
                if isinstance(out, torch.Tensor):
                    out = (out,)
                for key, tensor in zip(writes, out, strict=True):
                    values[key] = tensor
        except _NeedsSampling:
            return None
        return values
