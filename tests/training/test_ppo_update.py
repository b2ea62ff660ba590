"""PPOUpdate: the compiled step follows the eager one, sees the annealed learning rate, and checks its arguments."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_multicalf.agents import make_ppo_actor, make_ppo_loss, make_ppo_value
from torchrl_multicalf.training.ppo_update import LOSS_KEYS, PPOUpdate

OBS, ACT, N = 5, 2, 48


def build(compile: bool, *, lr: float = 3e-4, max_grad_norm: float | None = 0.5):
    torch.manual_seed(0)
    actor = make_ppo_actor(OBS, Bounded(-1.0, 1.0, shape=(ACT,)), hidden_sizes=(16, 16))
    loss, gae = make_ppo_loss(actor, make_ppo_value(OBS, hidden_sizes=(16, 16)))
    opt = torch.optim.Adam(loss.parameters(), lr=lr, eps=1e-5)
    return loss, gae, PPOUpdate(loss, opt, gae, max_grad_norm=max_grad_norm, compile=compile)


def rollout_batch(loss) -> TensorDict:
    """A collected-looking batch: the actor's actions and log-probabilities, then the env's next entries."""
    g = torch.Generator().manual_seed(1)
    with torch.no_grad():
        batch = loss.actor_network(TensorDict(observation=torch.randn(N, OBS, generator=g), batch_size=[N]))
    done = torch.zeros(N, 1, dtype=torch.bool)
    done[N // 2] = True
    batch["next"] = TensorDict(
        observation=torch.randn(N, OBS, generator=g),
        reward=torch.randn(N, 1, generator=g),
        done=done,
        terminated=done.clone(),
        batch_size=[N],
    )
    return batch


def params(loss) -> list[torch.Tensor]:
    return [p.detach().clone() for p in loss.parameters()]


def test_compiled_step_follows_eager_with_annealed_lr():
    # the entropy estimate samples: PPOUpdate compiles with fallback_random, so from the same seed both steps draw
    # the same numbers and leave the global generator in the same state
    torch._dynamo.reset()
    (eager_loss, _, eager), (comp_loss, _, compiled) = build(False), build(True)
    start = params(eager_loss)
    batch = eager.estimate(rollout_batch(eager_loss))
    for i in range(12):
        lr = 3e-4 * (1 - i / 12)
        eager.set_lr(lr)
        compiled.set_lr(lr)
        torch.manual_seed(i)
        out_e = eager(batch.clone())
        after_e = torch.rand(3)
        torch.manual_seed(i)
        out_c = compiled(batch.clone())
        assert torch.equal(torch.rand(3), after_e)
        for key in LOSS_KEYS:
            torch.testing.assert_close(out_c[key], out_e[key], rtol=0, atol=1e-6, msg=key)
    for p_e, p_c in zip(params(eager_loss), params(comp_loss), strict=True):
        torch.testing.assert_close(p_c, p_e, rtol=0, atol=1e-6)
    assert max((p - p0).abs().max().item() for p, p0 in zip(params(comp_loss), start, strict=True)) > 1e-3
    assert sorted(out_c.keys()) == sorted(LOSS_KEYS)
    assert not any(v.requires_grad for v in out_c.values())
    # the compiled step keeps the rate as a tensor, written in place
    assert isinstance(compiled.optimizer.param_groups[0]["lr"], torch.Tensor)
    assert compiled.lr == pytest.approx(3e-4 / 12, rel=1e-6) and eager.lr == pytest.approx(3e-4 / 12, rel=1e-15)


def test_compiled_step_reads_the_rate_at_every_call():
    loss, _, step = build(True)
    batch = step.estimate(rollout_batch(loss))
    step(batch.clone())  # compiles at lr=3e-4
    before = params(loss)
    step.set_lr(0.0)
    step(batch.clone())
    assert all(torch.equal(p, q) for p, q in zip(params(loss), before, strict=True))  # Adam with rate 0 stands still
    step.set_lr(1e-2)
    step(batch.clone())
    assert max((p - q).abs().max().item() for p, q in zip(params(loss), before, strict=True)) > 1e-3


def test_two_compiled_steps_in_one_process_update_their_own_parameters():
    # one compiled code object, two instances: each step reads and writes its own loss and optimiser
    (loss_a, _, step_a), (loss_b, _, step_b) = build(True), build(True, lr=1e-2)
    batch = step_a.estimate(rollout_batch(loss_a))
    step_a(batch.clone())
    a_before, b_before = params(loss_a), params(loss_b)
    step_b(batch.clone())
    assert all(torch.equal(p, q) for p, q in zip(params(loss_a), a_before, strict=True))
    assert max((p - q).abs().max().item() for p, q in zip(params(loss_b), b_before, strict=True)) > 1e-3


def test_estimate_is_the_advantage_module():
    loss, gae, step = build(False)
    batch = rollout_batch(loss)
    expected = gae(batch.clone())
    got = step.estimate(batch.clone())
    assert torch.equal(got["advantage"], expected["advantage"])
    assert torch.equal(got["value_target"], expected["value_target"])
    assert not got["advantage"].requires_grad


def test_gradient_clip():
    # max_grad_norm clips the loss's gradient norm before Adam (0 and None: off)
    assert build(False, max_grad_norm=0)[2].max_grad_norm is None
    loss, _, step = build(False, max_grad_norm=1e-8)
    seen = []
    step.optimizer.register_step_pre_hook(
        lambda opt, *_: seen.append(
            torch.nn.utils.get_total_norm([p.grad for p in loss.parameters() if p.grad is not None])
        )
    )
    step(step.estimate(rollout_batch(loss)))
    assert seen[0].item() == pytest.approx(1e-8, rel=1e-3)


@pytest.mark.parametrize(
    "kwargs, error, message",
    [
        ({"loss": "x"}, TypeError, "PPOUpdate: loss must be a ClipPPOLoss; got str."),
        ({"optimizer": None}, TypeError, "PPOUpdate: optimizer must be a torch.optim.Optimizer; got NoneType."),
        ({"advantage": 1}, TypeError, "PPOUpdate: advantage must be a TorchRL value estimator (e.g. GAE); got int."),
        ({"max_grad_norm": -1.0}, ValueError, "PPOUpdate: max_grad_norm must be a number >= 0 or None; got -1.0."),
        ({"max_grad_norm": "0.5"}, ValueError, "PPOUpdate: max_grad_norm must be a number >= 0 or None; got '0.5'."),
        ({"compile": "yes"}, TypeError, "PPOUpdate: compile must be True or False; got 'yes'."),
    ],
)
def test_bad_arguments(kwargs, error, message):
    loss, gae, step = build(False)
    args = {"loss": loss, "optimizer": step.optimizer, "advantage": gae, **kwargs}
    with pytest.raises(error) as info:
        PPOUpdate(args.pop("loss"), args.pop("optimizer"), args.pop("advantage"), **args)
    assert str(info.value) == message
