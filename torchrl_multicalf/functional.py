"""The Multi-CALF switching rule as pure tensor functions (Algorithm 1 of the paper).

No TensorDict, no state: everything is elementwise over broadcastable tensors whose last
dimension is ``1`` (the trailing shape of ``done`` and ``is_init`` in TorchRL).
:class:`~torchrl_multicalf.MultiCALFModule` and :class:`~torchrl_multicalf.MultiCALFTransform`
are thin shells around :func:`multicalf_step`, so the rule is written once.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Literal, NamedTuple

import torch

__all__ = [
    "ACCEPTANCES",
    "COMPARATORS",
    "IMPROVEMENTS",
    "MultiCALFStep",
    "clip_value",
    "multicalf_select",
    "multicalf_step",
    "safe_reference",
]

Improvement = Literal["relative", "paper"]
IMPROVEMENTS: tuple[str, ...] = ("relative", "paper")
#: The named comparators: the two improvement ratios, and the base critic scoring both actions.
COMPARATORS: tuple[str, ...] = ("relative", "paper", "same_critic", "calf")
#: How a candidate's win and the coin combine: ``"and"`` (Multi-CALF: both needed) or ``"or"`` (the CALF wrapper).
ACCEPTANCES: tuple[str, ...] = ("and", "or")
#: A comparator callable: ``(value_base, value_alt, v_dagger_base, v_dagger_alt) -> margin``, the margin
#: ``[*B, K]`` positive where candidate ``k`` beats the alternative, larger for a more preferred candidate.
Comparator = Callable[[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor], torch.Tensor]


def _check_nu(nu: float) -> None:
    if not isinstance(nu, (int, float)) or isinstance(nu, bool) or not nu > 0 or nu == float("inf"):
        raise ValueError(
            "nu must be a finite float > 0 (the threshold for updating the best-seen values v†; Theorem 1 needs "
            f"nu > 0); got {nu!r}."
        )


def _check_acceptance(acceptance: str, comparator, value_clip: float | None) -> None:
    if acceptance not in ACCEPTANCES:
        raise ValueError(f"acceptance must be one of {ACCEPTANCES}; got {acceptance!r}.")
    if acceptance == "or" and (comparator != "calf" or value_clip is None):
        raise ValueError(
            "acceptance='or' accepts the base on its critic alone, so it needs the CALF comparison and an upper bound "
            "on the base critic (comparator='calf', value_clip=...: then the critic acceptances are finitely many); "
            f"got comparator={comparator!r}, value_clip={value_clip!r}."
        )
    if value_clip is not None and (isinstance(value_clip, bool) or not isinstance(value_clip, (int, float))):
        raise ValueError(f"value_clip must be a float or None; got {value_clip!r}.")


def _check_commit(commit: int) -> None:
    if isinstance(commit, bool) or not isinstance(commit, int) or commit < 1:
        raise ValueError(
            f"commit must be an int >= 1 (the base steps an accepted base action commits to); got {commit!r}."
        )


def _check_shapes(expected: torch.Size | tuple[int, ...] | list[int], **tensors: torch.Tensor) -> None:
    """``ValueError`` naming the argument unless each tensor has exactly the ``expected`` shape (no broadcasting)."""
    expected = list(expected)
    for name, tensor in tensors.items():
        if list(tensor.shape) != expected:
            raise ValueError(
                f"{name} has shape {list(tensor.shape)}; expected {expected}, the shape of value_base ([*batch, 1] "
                "for one base, [*batch, K] for K candidates). The rule does not broadcast: a [B] tensor against a "
                "[B, 1] one would compare every env with every other."
            )


def _check_improvement(improvement: str) -> None:
    if improvement not in IMPROVEMENTS:
        raise ValueError(f"improvement must be one of {IMPROVEMENTS}; got {improvement!r}.")


def _check_comparator(comparator) -> None:
    if not callable(comparator) and comparator not in COMPARATORS:
        raise ValueError(
            f"comparator must be one of {COMPARATORS} or a callable (value_base, value_alt, v_dagger_base, "
            f"v_dagger_alt) -> margin; got {comparator!r}."
        )


def _ratio(delta: torch.Tensor, v_dagger: torch.Tensor, improvement: str, eps: float) -> torch.Tensor:
    if improvement == "paper":
        return delta / v_dagger
    return delta / (v_dagger.abs() + eps)


def multicalf_select(
    value_base: torch.Tensor,
    value_alt: torch.Tensor,
    v_dagger_base: torch.Tensor,
    v_dagger_alt: torch.Tensor,
    rho: torch.Tensor,
    uniform: torch.Tensor,
    *,
    nu: float,
    improvement: Improvement = "relative",
    eps: float = 1e-8,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    r"""One decision of Algorithm 1: which policy acts, and the updated best-seen values.

    With :math:`\Delta_b = V_b(s) - v^\dagger_b` and :math:`\Delta_a = V_a(s) - v^\dagger_a`,

    .. math::

        \text{use\_base} = (U < \rho) \wedge (r_b > r_a), \qquad
        r = \begin{cases} \Delta / v^\dagger & \text{``paper''} \\
                          \Delta / (|v^\dagger| + \epsilon) & \text{``relative''} \end{cases}

    and :math:`v^\dagger := V(s)` where :math:`\Delta \ge \nu`. ``"paper"`` is the ratio exactly as
    printed; it flips the comparison when :math:`v^\dagger < 0` (e.g. Pendulum's negative returns)
    and divides by zero when :math:`v^\dagger = 0`. ``"relative"`` keeps the meaning "which
    critic improved more, relative to its scale" for any sign.

    A non-finite ``value_base`` or ``value_alt`` never selects the base policy (the alternative
    carries the guarantee), and a non-finite value never becomes a reference value.

    Args:
        value_base (torch.Tensor): :math:`V_b(s_t)`, shape ``[..., 1]``.
        value_alt (torch.Tensor): :math:`V_a(s_t)`.
        v_dagger_base (torch.Tensor): best-seen base value :math:`v^\dagger_b`.
        v_dagger_alt (torch.Tensor): best-seen alternative value :math:`v^\dagger_a`.
        rho (torch.Tensor): acceptance probability :math:`\rho_t` in ``[0, 1]``.
        uniform (torch.Tensor): the coin :math:`U_t \sim \mathcal{U}[0, 1)`.

    Keyword Args:
        nu (float): update threshold :math:`\nu \ge 0`.
        improvement (str): ``"relative"`` or ``"paper"``. Defaults to ``"relative"``.
        eps (float): denominator floor of ``"relative"``. Defaults to ``1e-8``.

    Returns:
        ``(use_base, new_v_dagger_base, new_v_dagger_alt)``, broadcast to a common shape.

    Examples:
        >>> t = torch.tensor
        >>> use_base, vb, va = multicalf_select(
        ...     t([[2.0], [2.0]]), t([[1.0], [1.0]]), t([[1.0], [1.0]]), t([[1.0], [1.0]]),
        ...     rho=t([[0.8], [0.8]]), uniform=t([[0.5], [0.9]]), nu=0.5)
        >>> use_base.flatten().tolist(), vb.flatten().tolist(), va.flatten().tolist()
        ([True, False], [2.0, 2.0], [1.0, 1.0])
    """
    _check_nu(nu)
    _check_improvement(improvement)
    _check_shapes(
        value_base.shape,
        value_alt=value_alt,
        v_dagger_base=v_dagger_base,
        v_dagger_alt=v_dagger_alt,
        rho=rho,
        uniform=uniform,
    )
    finite_base, finite_alt = torch.isfinite(value_base), torch.isfinite(value_alt)
    margin = _margin(improvement, value_base, value_alt, v_dagger_base, v_dagger_alt, None, eps)
    _, use_base, _ = _choose(margin, finite_base, rho, uniform, finite_alt)
    return (
        use_base,
        _updated_reference(value_base, v_dagger_base, finite_base, nu),
        _updated_reference(value_alt, v_dagger_alt, finite_alt, nu),
    )


def _updated_reference(value, v_dagger, finite, nu):
    """The nu rule: ``v†`` becomes the (finite) value where it improved on ``v†`` by at least ``nu``."""
    return torch.where((value - v_dagger >= nu) & finite, value, v_dagger)


def clip_value(value: torch.Tensor, value_clip: float | None) -> torch.Tensor:
    """``value`` bounded above by ``value_clip`` (the CALF wrapper's critic bound; ``None``: unchanged; NaN stays NaN).

    Examples:
        >>> clip_value(torch.tensor([-1.0, 2.0, float("nan")]), 0.0).tolist()
        [-1.0, 0.0, nan]
    """
    if value_clip is None:
        return value
    return torch.where(value > value_clip, value_clip, value)


def safe_reference(value: torch.Tensor) -> torch.Tensor:
    """``value`` where finite, else ``-inf``: the first finite value then replaces it.

    Algorithm 1 starts an episode with :math:`v^\\dagger := V(S_0)`. A non-finite
    :math:`V(S_0)` would freeze :math:`v^\\dagger` at NaN for the whole episode; ``-inf`` is
    overtaken by the first finite value (its improvement is ``+inf >= nu``).

    Examples:
        >>> safe_reference(torch.tensor([1.0, float("nan"), float("inf")])).tolist()
        [1.0, -inf, -inf]
    """
    return _safe_reference(value, torch.isfinite(value))


def _safe_reference(value: torch.Tensor, finite: torch.Tensor) -> torch.Tensor:
    return torch.where(finite, value, float("-inf"))


class MultiCALFStep(NamedTuple):
    """Output of :func:`multicalf_step`."""

    action: torch.Tensor
    use_base: torch.Tensor
    nonfinite: torch.Tensor
    rho: torch.Tensor
    next_step: torch.Tensor
    next_base_count: torch.Tensor
    next_v_dagger_base: torch.Tensor
    next_v_dagger_alt: torch.Tensor
    value_base_init: torch.Tensor
    uniform: torch.Tensor
    choice: torch.Tensor
    value_base: torch.Tensor  # the base values the rule compared (clipped at value_clip)
    next_commit_left: torch.Tensor | None = None
    next_commit_choice: torch.Tensor | None = None


def _margin(comparator, value_base, value_alt, v_dagger_base, v_dagger_alt, value_base_at_alt, eps, nu=0.0):
    """``[*B, K]``: how much each candidate beats the alternative (positive: it does)."""
    if comparator == "calf":  # the CALF wrapper: the base improved on its own v† by nu (>= nu wins, so 0 wins too)
        # sign(d - nu) is exact in floating point (Sterbenz: d - nu is exact where d is near nu), so the next float up
        # makes d == nu a positive margin; the CALF wrapper compares the base with its own best-seen value only
        return torch.nextafter(value_base - v_dagger_base - nu, value_base.new_full((), float("inf")))
    if comparator == "same_critic":
        if value_base_at_alt is None:
            raise ValueError(
                "comparator='same_critic' needs value_base_at_alt, the base critics at the alternative's action."
            )
        return value_base - value_base_at_alt
    if callable(comparator):
        margin = comparator(value_base, value_alt, v_dagger_base, v_dagger_alt)
        if margin.shape != value_base.shape:
            raise ValueError(
                f"the comparator returned a margin of shape {list(margin.shape)}; expected {list(value_base.shape)} "
                "(one per env and candidate, like value_base)."
            )
        return margin
    r_base = _ratio(value_base - v_dagger_base, v_dagger_base, comparator, eps)
    r_alt = _ratio(value_alt - v_dagger_alt, v_dagger_alt, comparator, eps)
    return r_base - r_alt


def _choose(margin, eligible, rho, uniform, finite_alt, acceptance="and"):
    """The best eligible candidate (ties: the lower index), whether it is accepted, and whether it was eligible.

    The one decision of the rule, for K >= 1 candidates (``margin`` and ``eligible`` ``[*B, K]``; the rest
    ``[*B, 1]``). ``uniform < rho`` is compared in the wider of the two dtypes (``rho`` is float64 for this
    package's schedules). With K = 1 the argmax is skipped (``best`` is ``None``): the same decision, fewer
    kernels on the per-step path.
    """
    if margin.shape[-1] == 1:  # NaN margins are never > 0, so no masking is needed either
        best, best_margin, eligible_best = None, margin, eligible
    else:
        margin = torch.where(eligible & (margin == margin), margin, float("-inf"))
        best = margin.argmax(-1, keepdim=True)
        best_margin, eligible_best = margin.gather(-1, best), eligible.gather(-1, best)
    coin = uniform < rho
    wins = best_margin > 0
    accepted = coin & wins if acceptance == "and" else coin | wins
    return best, accepted & eligible_best & finite_alt, eligible_best


def multicalf_step(
    *,
    action_base: torch.Tensor,
    action_alt: torch.Tensor,
    value_base: torch.Tensor,
    value_alt: torch.Tensor,
    is_init: torch.Tensor,
    step: torch.Tensor,
    base_count: torch.Tensor,
    v_dagger_base: torch.Tensor,
    v_dagger_alt: torch.Tensor,
    value_base_init: torch.Tensor,
    rho_fn,
    uniform: torch.Tensor | Callable[[torch.Tensor, torch.Tensor], torch.Tensor],
    nu: float,
    improvement: Improvement = "relative",
    monotone_guard: bool = False,
    eps: float = 1e-8,
    validate: bool = True,
    comparator: str | Comparator | None = None,
    value_base_at_alt: torch.Tensor | None = None,
    commit: int = 1,
    commit_left: torch.Tensor | None = None,
    commit_choice: torch.Tensor | None = None,
    acceptance: str = "and",
    value_clip: float | None = None,
    in_goal: torch.Tensor | None = None,
) -> MultiCALFStep:
    r"""One full step of Algorithm 1 for a batch of envs, episode starts included.

    Where ``is_init`` is set the episode (re)starts: :math:`v^\dagger := V(S_0)` for both
    critics (:func:`safe_reference`), ``step := 0``, ``base_count := 0`` and
    :math:`V_b(S_0)` is remembered for ``monotone_guard``. Then :math:`\rho_t` =
    ``rho_fn(step)``, zeroed where ``monotone_guard`` and :math:`V_b(s) < V_b(S_0)` (Theorem 2's
    condition), and :func:`multicalf_select` decides.

    The per-env tensors have shape ``[*B, 1]``; actions ``[*B, *A]``. ``validate=False`` skips
    the option and shape checks (for callers that ran them once, e.g.
    :class:`~torchrl_multicalf.modules.rule.MultiCALFRule`). ``uniform`` may be a callable
    ``(step, value_base_init) -> coins`` of the counters after the episode-start reset (given the
    first candidate's ``value_base_init``).

    **K candidates.** With ``value_base``, ``v_dagger_base`` and ``value_base_init`` of shape
    ``[*B, K]`` and ``action_base`` ``[*B, K, *A]``, each candidate has its own best-seen value,
    updated by the :math:`\nu` rule; the candidate that beats the alternative by the largest margin
    (finite values only; ties go to the lower index) is accepted with probability :math:`\rho_t`, else
    the alternative acts. ``monotone_guard`` excludes a candidate whose value fell below its
    :math:`V_k(S_0)`. ``choice`` is the acting candidate's index, ``K`` for the alternative.

    **Comparators.** ``comparator`` (default: ``improvement``) decides when a candidate beats the
    alternative: ``"relative"`` / ``"paper"`` compare the improvement ratios :math:`r_k > r_a`;
    ``"same_critic"`` compares the candidate's own critic on both actions,
    :math:`Q_k(s, a_k) > Q_k(s, a_a)` (``value_base_at_alt`` holds :math:`Q_k(s, a_a)`); a callable
    ``(value_base, value_alt, v_dagger_base, v_dagger_alt) -> margin`` of shape ``[*B, K]`` (positive
    where the candidate wins) is the user's own. The guarantee does not depend on it: the candidate
    still acts only with probability :math:`\rho_t`.

    **The CALF wrapper's rule** (``comparator="calf"``, ``acceptance="or"``, ``value_clip``): a single base
    critic, clipped above at ``value_clip``, accepts the base where it improved on its own best-seen value by
    ``nu`` (:math:`V_b - v^\dagger_b \ge \nu`, no coin), *or* where the coin falls (:math:`U_t < \rho_t`);
    the alternative's value is not compared (its non-finiteness does not block the base). ``acceptance="and"``
    needs both (Multi-CALF's combination, with the CALF comparison). Its guarantee is the CALF argument:
    :math:`v^\dagger_b` rises by at least :math:`\nu` at each critic acceptance and is bounded by
    ``value_clip``, so critic acceptances are finitely many, and coin acceptances are by Borel-Cantelli.
    ``in_goal`` (bool ``[*B, 1]``, optional) is the goal lock: where it is set the alternative acts and,
    as the CALF wrapper publishes it, no best-seen value is updated (:math:`v^\dagger` moves only at
    states outside the goal set; an episode that starts inside it still starts from :math:`V(S_0)`).

    **Commitment.** With ``commit=k > 1`` an accepted base action (the coin fell and the candidate
    won) commits the rule to that candidate for the next ``k - 1`` steps: it acts there without a
    coin, unless a value is non-finite or (with ``monotone_guard``) the candidate fell below its
    :math:`V(S_0)`, which ends the commitment. Each committed step counts as a base action. The
    per-env ``commit_left`` (steps still committed) and ``commit_choice`` (the candidate) are state
    (``[*B, 1]`` int64, zeroed at an episode start). Theorem 1 still holds: every acceptance needs
    :math:`U_t < \rho_t`, which happens finitely often (Borel-Cantelli, :math:`\sum_t \rho_t < \infty`),
    and each brings at most ``k`` base actions, so the base acts finitely often; the expected number
    of base actions is at most ``k * relax.total()``.

    Examples:
        >>> one = torch.ones(2, 1)
        >>> out = multicalf_step(
        ...     action_base=torch.ones(2, 3), action_alt=torch.zeros(2, 3),
        ...     value_base=torch.tensor([[1.0], [3.0]]), value_alt=one,
        ...     is_init=torch.tensor([[True], [False]]), step=torch.tensor([[7], [2]]),
        ...     base_count=torch.tensor([[4], [1]]), v_dagger_base=one, v_dagger_alt=one,
        ...     value_base_init=one, rho_fn=lambda t: torch.ones(t.shape), uniform=0.5 * one, nu=0.1)
        >>> out.action.tolist(), out.next_step.flatten().tolist(), out.next_base_count.flatten().tolist()
        ([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], [1, 3], [0, 2])
    """
    comparator = improvement if comparator is None else comparator
    num_bases = value_base.shape[-1]
    if validate:
        expected = (
            action_alt.shape
            if num_bases == 1
            else (*action_alt.shape[: value_base.dim() - 1], num_bases, *action_alt.shape[value_base.dim() - 1 :])
        )
        if action_base.shape != torch.Size(expected):
            raise ValueError(
                "the base and alternative actions must have the same shape; got "
                f"{tuple(action_base.shape)} (base) and {tuple(action_alt.shape)} (alternative); with K > 1 "
                "candidates the base's has a candidate dimension after the batch."
            )
        _check_shapes(value_base.shape, v_dagger_base=v_dagger_base, value_base_init=value_base_init)
        per_env = {"value_alt": value_alt, "is_init": is_init, "step": step, "base_count": base_count}
        if isinstance(uniform, torch.Tensor):
            per_env["uniform"] = uniform
        _check_shapes((*value_base.shape[:-1], 1), v_dagger_alt=v_dagger_alt, **per_env)
        if value_base_at_alt is not None:
            _check_shapes(value_base.shape, value_base_at_alt=value_base_at_alt)
        _check_nu(nu)
        _check_improvement(improvement)
        _check_comparator(comparator)
        _check_commit(commit)
        _check_acceptance(acceptance, comparator, value_clip)
        if in_goal is not None:
            _check_shapes((*value_base.shape[:-1], 1), in_goal=in_goal)
        if commit > 1:
            if commit_left is None or commit_choice is None:
                raise ValueError(f"commit={commit} needs the commit_left and commit_choice state ([*batch, 1] int64).")
            _check_shapes((*value_base.shape[:-1], 1), commit_left=commit_left, commit_choice=commit_choice)
    value_base = clip_value(value_base, value_clip)
    finite_base, finite_alt = torch.isfinite(value_base), torch.isfinite(value_alt)
    step = torch.where(is_init, 0, step)
    base_count = torch.where(is_init, 0, base_count)
    v_dagger_base = torch.where(is_init, _safe_reference(value_base, finite_base), v_dagger_base)
    v_dagger_alt = torch.where(is_init, _safe_reference(value_alt, finite_alt), v_dagger_alt)
    value_base_init = torch.where(is_init, value_base, value_base_init)
    if callable(uniform):  # coins keyed by the post-reset counters (see MultiCALFRule's seed=)
        uniform = uniform(step, value_base_init if num_bases == 1 else value_base_init[..., :1])
    rho = rho_fn(step)  # float64 for this package's schedules: compared with the coin in float64
    margin = _margin(comparator, value_base, value_alt, v_dagger_base, v_dagger_alt, value_base_at_alt, eps, nu)
    eligible = finite_base & (value_base >= value_base_init) if monotone_guard else finite_base
    if in_goal is not None:  # the goal lock: inside the goal set the alternative acts
        eligible = eligible & ~in_goal
    # the CALF comparison does not read the alternative's value, so its non-finiteness does not block the base
    alt_ok = torch.ones_like(finite_alt) if comparator == "calf" else finite_alt
    best, use_base, eligible_best = _choose(margin, eligible, rho, uniform, alt_ok, acceptance)
    next_commit_left = next_commit_choice = None
    if commit > 1:
        assert commit_left is not None and commit_choice is not None
        commit_left = torch.where(is_init, 0, commit_left)
        # a committed step: the committed candidate acts if its value (and the alternative's) is finite and, with
        # monotone_guard, it has not fallen below its V(S_0); otherwise the commitment ends and the rule decides
        held = eligible & alt_ok if num_bases == 1 else eligible.gather(-1, commit_choice) & alt_ok
        committed = (commit_left > 0) & held
        accepted = use_base & ~committed
        chosen = torch.zeros_like(commit_choice) if best is None else best
        next_commit_left = torch.where(committed, commit_left - 1, torch.where(accepted, commit - 1, 0))
        next_commit_choice = torch.where(committed, commit_choice, torch.where(accepted, chosen, 0))
        if best is not None:
            best = torch.where(committed, commit_choice, best)
        use_base = use_base | committed
    if monotone_guard:  # Theorem 2: no acceptance probability where the (chosen) candidate fell below V(S_0)
        rho = torch.where(eligible_best, rho, 0.0)
    if rho.dtype != value_base.dtype:
        rho = rho.to(value_base.dtype)
    new_vdb = _updated_reference(value_base, v_dagger_base, finite_base, nu)
    new_vda = _updated_reference(value_alt, v_dagger_alt, finite_alt, nu)
    if in_goal is not None:  # the published goal lock: v† is updated only outside the goal set
        new_vdb = torch.where(in_goal, v_dagger_base, new_vdb)
        new_vda = torch.where(in_goal, v_dagger_alt, new_vda)
    choice = torch.where(use_base, 0 if best is None else best, num_bases)
    nonfinite = ~(finite_base.all(-1, keepdim=True) & finite_alt) if num_bases > 1 else ~(finite_base & finite_alt)
    if num_bases > 1:  # the chosen candidate's action: gather along the candidate dimension
        assert best is not None
        dim = value_base.dim() - 1
        index = best.reshape(best.shape + (1,) * (action_base.dim() - dim - 1)).expand(
            *action_base.shape[:dim], 1, *action_base.shape[dim + 1 :]
        )
        action_base_chosen = action_base.gather(dim, index).squeeze(dim)
    else:
        action_base_chosen = action_base
    extra = max(action_base_chosen.dim() - use_base.dim(), -1)
    mask = use_base if extra == 0 else use_base.reshape(use_base.shape[:-1] + (1,) * (extra + 1))
    action = torch.where(mask, action_base_chosen, action_alt)
    return MultiCALFStep(
        action=action,
        use_base=use_base,
        nonfinite=nonfinite,
        rho=rho,
        next_step=step + 1,
        next_base_count=base_count + use_base,  # bool promotes to the counter's integer dtype
        next_v_dagger_base=new_vdb,
        next_v_dagger_alt=new_vda,
        value_base_init=value_base_init,
        uniform=uniform,
        choice=choice,
        value_base=value_base,
        next_commit_left=next_commit_left,
        next_commit_choice=next_commit_choice,
    )
