"""TD3Update: the compiled steps follow the eager ones without recompiling, and check their arguments."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict._pytree import PYTREE_REGISTERED_TDS
from torch.utils._pytree import SUPPORTED_NODES
from torchrl.data import Bounded

from torchrl_multicalf.agents import make_td3_actor, make_td3_loss, make_td3_qvalue
from torchrl_multicalf.training.td3_update import TD3Update

from .test_helpers import td3_batch


@pytest.fixture
def pytree_registry():
    """Restore torch's pytree registry after a compiled TD3Update took the TensorDict classes out of it."""
    saved = dict(SUPPORTED_NODES)
    yield
    SUPPORTED_NODES.clear()
    SUPPORTED_NODES.update(saved)


def build(compile: bool | str, *, policy_noise: float = 0.0) -> TD3Update:
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    actor, qvalue = make_td3_actor(4, spec, hidden_sizes=[16]), make_td3_qvalue(4, 2, hidden_sizes=[16])
    loss, updater = make_td3_loss(actor, qvalue, spec, policy_noise=policy_noise)
    kw = {"lr": 1e-3, "eps": 1e-4, "fused": True}
    opt_actor = torch.optim.Adam(loss.actor_network_params.flatten_keys().values(), **kw)
    opt_critic = torch.optim.Adam(loss.qvalue_network_params.flatten_keys().values(), **kw)
    return TD3Update(loss, updater, opt_actor, opt_critic, compile=compile)


def state(update: TD3Update) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in update.loss.state_dict().items()}


@pytest.mark.parametrize("compile", [True, "critic", "dynamo"])
def test_compiled_steps_follow_eager_and_compile_once(eager_random_numbers, pytree_registry, compile):
    # One compiled and one eager update from the same weights, the target smoothing noise on, each step seeded
    # alike: inductor's graphs draw eager torch's random numbers (TD3Update sets fallback_random itself), so the
    # runs differ by float rounding only; "dynamo" runs eager kernels on the captured graphs: bit for bit. The eager
    # actor (collection) runs between the first updates, then not, then between every other one: each step compiles
    # at its first call and never again (a step that recompiled every call would hit Dynamo's recompile limit,
    # made an error here instead of a silent fall back to eager).
    torch._dynamo.reset()
    eager, compiled = build(False, policy_noise=0.2), build(compile, policy_noise=0.2)
    start = state(eager)
    tol = {"rtol": 0.0, "atol": 0.0} if compile == "dynamo" else {"rtol": 0.0, "atol": 1e-6}
    # a compiled update takes TensorDicts out of torch's pytree registry for its own calls only
    assert all(td in SUPPORTED_NODES for td in PYTREE_REGISTERED_TDS)
    actor_call = TensorDict(observation=torch.zeros(1, 4), batch_size=[1])
    frames = torch._dynamo.utils.counters["frames"]

    def both(i: int, *, collect: bool) -> None:
        sample = td3_batch(i)
        torch.manual_seed(100 + i)
        q_e = eager.critic_step(sample.clone())
        torch.manual_seed(100 + i)
        before = frames["ok"]
        q_c = compiled.critic_step(sample.clone())
        after_critic = frames["ok"]
        torch.testing.assert_close(q_c, q_e, **tol)
        assert not q_c.requires_grad
        torch.testing.assert_close(compiled.actor_step(sample.clone()), eager.actor_step(sample.clone()), **tol)
        if i == 0:  # the first calls compile (with "critic" and "dynamo" the actor step is captured, eager kernels)
            assert after_critic > before and frames["ok"] > after_critic
        if collect:
            with torch.no_grad():
                compiled.loss.actor_network(actor_call.clone())

    with torch._dynamo.config.patch(fail_on_recompile_limit_hit=True):
        both(0, collect=True)
        compiled_frames = frames["ok"]
        for i in range(1, 21):
            both(i, collect=i < 6 or (i >= 9 and bool(i % 2)))
    assert frames["ok"] == compiled_frames
    # and between its calls the user's process keeps TensorDicts in torch's pytree registry
    assert TensorDict in SUPPORTED_NODES
    after_e, after_c = state(eager), state(compiled)
    assert set(after_c) == set(start)
    for key, value in after_e.items():  # critics, actor and the soft-updated targets
        torch.testing.assert_close(after_c[key], value, **(tol if compile == "dynamo" else {**tol, "atol": 1e-5}))
    moved = {k for k in start if not torch.equal(after_c[k], start[k])}
    assert any("target_actor" in k for k in moved) and any("target_qvalue" in k for k in moved)
    assert any(k.startswith("actor_network") for k in moved) and any(k.startswith("qvalue_network") for k in moved)
    # the rest (a second update object) is the mechanism of Dynamo's guards, whatever the backend: checked on the
    # training script's default only, where each extra compile costs 10-25 s here
    if compile != "critic":
        return
    # a second compiled update in the same process steps its own networks and optimisers, not the first's
    # (Dynamo caches per code object: the guards on the update object keep the two apart)
    second = build(compile)
    first_before, second_before = state(compiled), state(second)
    second.critic_step(td3_batch(21))
    second.actor_step(td3_batch(21))
    assert all(torch.equal(v, first_before[k]) for k, v in state(compiled).items())
    moved = {k for k, v in state(second).items() if not torch.equal(v, second_before[k])}
    assert any(k.startswith("qvalue_network") for k in moved) and any(k.startswith("actor_network") for k in moved)


@pytest.mark.parametrize(
    "position, value, message",
    [
        (0, "x", "TD3Update: loss must be a TD3Loss; got str."),
        (1, None, "TD3Update: target_updater must be a SoftUpdate; got NoneType."),
        (2, [], "TD3Update: actor_optimizer must be a torch.optim.Optimizer; got list."),
        (3, 1, "TD3Update: critic_optimizer must be a torch.optim.Optimizer; got int."),
    ],
)
def test_bad_arguments(position, value, message):
    u = build(False)
    args = [u.loss, u.target_updater, u.actor_optimizer, u.critic_optimizer]
    args[position] = value
    with pytest.raises(TypeError) as info:
        TD3Update(*args)
    assert str(info.value) == message
    with pytest.raises(TypeError, match=r"^TD3Update: compile must be True, False, 'critic' or 'dynamo'; got 1\.$"):
        TD3Update(u.loss, u.target_updater, u.actor_optimizer, u.critic_optimizer, compile=1)
    with pytest.raises(
        ValueError, match=r"^TD3Update: compile must be True, False, 'critic' or 'dynamo'; got 'actor'\.$"
    ):
        TD3Update(u.loss, u.target_updater, u.actor_optimizer, u.critic_optimizer, compile="actor")
