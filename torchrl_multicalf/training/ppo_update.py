"""The PPO update: the advantage estimate and the gradient step (ClipPPOLoss, backward, clip, Adam)."""

from __future__ import annotations

import torch
from tensordict import TensorDictBase
from torchrl.objectives import ClipPPOLoss
from torchrl.objectives.value import ValueEstimatorBase

from torchrl_multicalf.compile import compile_settings

__all__ = ["PPOUpdate"]

LOSS_KEYS = ("loss_objective", "loss_critic", "loss_entropy")


class PPOUpdate:
    r"""The PPO update as ``scripts/train_ppo.py`` runs it: the advantage estimate and the gradient step.

    :meth:`estimate` writes the advantage and value target into a batch (``GAE``, without gradients;
    the script calls it once per epoch, as TorchRL's sota recipe). Calling the object runs one
    gradient step on a minibatch: ``ClipPPOLoss``, backward of the sum of its three terms, the
    gradient-norm clip over the loss's parameters, ``optimizer.step()`` and ``zero_grad``; it
    returns the three loss terms, detached.

    With ``compile=True`` the gradient step runs under ``torch.compile`` with
    :func:`~torchrl_multicalf.compile_settings` (``fullgraph=False``: ``backward()`` splits the
    step into the loss graph and the optimiser graph, and autograd runs the compiled backward in
    between). On this project's CPU that takes a step of the Hopper PPO networks (64x64, minibatch
    64) from 4.3-5.5 ms to 1.6 ms (``benchmarks/bench_ppo_update.py``); the first call compiles (about
    17 s, a C++ compiler needed). The estimate stays eager: compiled, GAE's graph breaks write new
    keys into the batch and compile again on every epoch.

    A Python float learning rate would be a guarded constant of the graph, so every annealed value
    would compile again; a compiled step therefore keeps the rate as a 0-d tensor in the
    optimiser's parameter groups and :meth:`set_lr` writes into it: the annealed rate reaches the
    compiled graph, which reads it at every call. The
    step is compiled with inductor's ``fallback_random``: the coins of the loss (``TanhNormal``'s
    sampled entropy estimate) are drawn by eager torch's generator, the same numbers as an eager
    step, so the losses, the parameters and the global random state (the minibatch draws that
    follow) are the eager run's to float rounding (``tests/training/test_ppo_update.py``).

    Args:
        loss (ClipPPOLoss): the loss; its ``parameters()`` are clipped.
        optimizer (torch.optim.Optimizer): over the loss's parameters.
        advantage (ValueEstimatorBase): the advantage estimator (``GAE``).

    Keyword Args:
        max_grad_norm (float, optional): the gradient-norm clip; ``None`` or ``0``: off. Defaults to ``None``.
        compile (bool): compile the step. Defaults to ``False``.

    Examples:
        >>> from tensordict import TensorDict
        >>> from torchrl.data import Bounded
        >>> from torchrl_multicalf.agents import make_ppo_actor, make_ppo_loss, make_ppo_value
        >>> _ = torch.manual_seed(0)
        >>> actor = make_ppo_actor(3, Bounded(-1.0, 1.0, shape=(1,)), hidden_sizes=(8,))
        >>> loss, gae = make_ppo_loss(actor, make_ppo_value(3, hidden_sizes=(8,)))
        >>> step = PPOUpdate(loss, torch.optim.Adam(loss.parameters(), lr=1e-3), gae, max_grad_norm=0.5)
        >>> with torch.no_grad():  # what a collector gathers
        ...     batch = actor(TensorDict(observation=torch.randn(16, 3), batch_size=[16]))
        >>> batch["next"] = TensorDict(observation=torch.randn(16, 3), reward=torch.randn(16, 1),
        ...                            done=torch.zeros(16, 1, dtype=torch.bool),
        ...                            terminated=torch.zeros(16, 1, dtype=torch.bool), batch_size=[16])
        >>> batch = step.estimate(batch)
        >>> batch["advantage"].shape
        torch.Size([16, 1])
        >>> sorted(step(batch).keys())
        ['loss_critic', 'loss_entropy', 'loss_objective']
        >>> step.set_lr(5e-4); step.lr
        0.0005
    """

    def __init__(
        self,
        loss: ClipPPOLoss,
        optimizer: torch.optim.Optimizer,
        advantage: ValueEstimatorBase,
        *,
        max_grad_norm: float | None = None,
        compile: bool = False,
    ) -> None:
        if not isinstance(loss, ClipPPOLoss):
            raise TypeError(f"PPOUpdate: loss must be a ClipPPOLoss; got {type(loss).__name__}.")
        if not isinstance(optimizer, torch.optim.Optimizer):
            raise TypeError(f"PPOUpdate: optimizer must be a torch.optim.Optimizer; got {type(optimizer).__name__}.")
        if not isinstance(advantage, ValueEstimatorBase):
            raise TypeError(
                f"PPOUpdate: advantage must be a TorchRL value estimator (e.g. GAE); got {type(advantage).__name__}."
            )
        if max_grad_norm is not None and (
            isinstance(max_grad_norm, bool) or not isinstance(max_grad_norm, (int, float)) or not max_grad_norm >= 0
        ):
            raise ValueError(f"PPOUpdate: max_grad_norm must be a number >= 0 or None; got {max_grad_norm!r}.")
        if not isinstance(compile, bool):
            raise TypeError(f"PPOUpdate: compile must be True or False; got {compile!r}.")
        self.loss = loss
        self.optimizer = optimizer
        self.advantage = advantage
        self.max_grad_norm = max_grad_norm or None
        self._params = list(loss.parameters())
        if compile:  # a Python float is a guarded constant (each new value compiles again); a tensor is read
            for group in optimizer.param_groups:
                if not isinstance(group["lr"], torch.Tensor):
                    group["lr"] = torch.tensor(float(group["lr"]))
            # fallback_random: the graph draws eager torch's random numbers (see the docstring)
            self._step = torch.compile(
                self._eager_step, **compile_settings(fullgraph=False, options={"fallback_random": True})
            )
        else:
            self._step = self._eager_step

    def _eager_step(self, sample: TensorDictBase) -> TensorDictBase:
        out = self.loss(sample)
        keys = [key for key in out.keys() if isinstance(key, str) and key.startswith("loss_")]
        total = sum((out[key] for key in keys[1:]), out[keys[0]])
        total.backward()
        if self.max_grad_norm is not None:
            torch.nn.utils.clip_grad_norm_(self._params, self.max_grad_norm)
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        return out.select(*keys).detach()

    @torch.no_grad()
    def estimate(self, batch: TensorDictBase) -> TensorDictBase:
        """``batch`` with the advantage and value target written (no gradients), and the cost's too when the loss
        has a ``cost_value_estimator`` (:class:`~torchrl_multicalf.objectives.PPOLagrangianLoss`)."""
        batch = self.advantage(batch)
        cost_estimator = getattr(self.loss, "cost_value_estimator", None)
        return batch if cost_estimator is None else cost_estimator(batch)

    def __call__(self, sample: TensorDictBase) -> TensorDictBase:
        """The step on ``sample``; returns the loss terms (detached)."""
        return self._step(sample)

    def set_lr(self, lr: float) -> None:
        """Set the learning rate of every parameter group (in place when it is a tensor)."""
        for group in self.optimizer.param_groups:
            if isinstance(group["lr"], torch.Tensor):
                group["lr"].fill_(lr)
            else:
                group["lr"] = lr

    @property
    def lr(self) -> float:
        """The first parameter group's learning rate, as a float."""
        return float(self.optimizer.param_groups[0]["lr"])
