"""make_adam: the fused kernel gives TD3Loss's update up to float rounding; a restored state runs as asked."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_multicalf.agents import make_td3_actor, make_td3_loss, make_td3_qvalue
from torchrl_multicalf.training.helpers import make_adam


def td3_batch(seed: int) -> TensorDict:
    g = torch.Generator().manual_seed(seed)
    obs = torch.randn(32, 4, generator=g)
    return TensorDict(
        observation=obs,
        action=torch.rand(32, 2, generator=g) * 2 - 1,
        next=TensorDict(
            observation=obs + 0.1,
            reward=torch.randn(32, 1, generator=g),
            done=torch.zeros(32, 1, dtype=torch.bool),
            terminated=torch.zeros(32, 1, dtype=torch.bool),
            batch_size=[32],
        ),
        batch_size=[32],
    )


def train_td3(fused: bool, steps: int, *, switch_at: int | None = None) -> TensorDict:
    torch.manual_seed(0)
    spec = Bounded(-1.0, 1.0, shape=(2,))
    actor, qvalue = make_td3_actor(4, spec, hidden_sizes=[16]), make_td3_qvalue(4, 2, hidden_sizes=[16])
    loss, _ = make_td3_loss(actor, qvalue, spec)
    params = loss.qvalue_network_params.flatten_keys().values()
    opt = make_adam(params, lr=1e-3, eps=1e-4, fused=fused)
    for step in range(steps):
        if step == switch_at:  # as a resumed run: the saved state, the other kernel
            opt = make_adam(params, lr=1e-3, eps=1e-4, fused=not fused, state=opt.state_dict())
        torch.manual_seed(step)  # the target-policy noise
        q_loss, _ = loss.value_loss(td3_batch(step))
        q_loss.backward()
        opt.step()
        opt.zero_grad(set_to_none=True)
    return loss.qvalue_network_params.detach().clone()


def test_fused_adam_is_torchs_default_update_up_to_rounding():
    default, fused = train_td3(False, 30), train_td3(True, 30)
    moved = (train_td3(False, 0) - default).abs().flatten_keys()
    diffs = (default - fused).abs().flatten_keys()
    assert min(v.max().item() for v in moved.values()) > 1e-3  # 30 updates moved every parameter
    assert max(v.max().item() for v in diffs.values()) < 1e-5  # the fused kernel made the same updates


def test_a_restored_state_continues_with_the_kernel_asked_for():
    straight, switched = train_td3(False, 30), train_td3(False, 30, switch_at=15)
    diffs = (straight - switched).abs().flatten_keys()
    assert max(v.max().item() for v in diffs.values()) < 1e-5
    w = torch.nn.Parameter(torch.ones(2))
    saved = make_adam([w], lr=0.1, eps=1e-8, fused=True).state_dict()
    assert make_adam([w], lr=0.1, eps=1e-8, fused=False, state=saved).param_groups[0]["fused"] is False


def test_fused_must_be_a_bool():
    with pytest.raises(TypeError, match="optim.fused must be true or false; got 'yes'"):
        make_adam([torch.nn.Parameter(torch.ones(1))], lr=0.1, eps=1e-8, fused="yes")


def test_unfinished_evaluation_episodes_are_counted_not_averaged():
    from torchrl_multicalf.testing import ConstantActor, MockEnv
    from torchrl_multicalf.training.helpers import eval_metrics, evaluate_episodes

    # MockEnv's reward is the action (0.5); the 6-step episode has not ended after 4 steps
    returns, lengths, finished = evaluate_episodes(MockEnv([2, 6, 3]), ConstantActor([0.5]), max_steps=4)
    assert (returns.tolist(), lengths.tolist(), finished.tolist()) == ([1.0, 2.0, 1.5], [2, 4, 3], [True, False, True])
    metrics = eval_metrics(returns, lengths, finished)
    assert metrics == {
        "eval/reward": 1.25,
        "eval/reward_std": pytest.approx(0.3535533905932738),
        "eval/episode_length": 2.5,
        "eval/unfinished": 1.0,
    }


def test_plot_learning_curve_leaves_the_callers_backend(tmp_path):
    # it used to call matplotlib.use("Agg"), which switched a notebook's backend; a fresh process sees the truth
    import subprocess
    import sys

    code = f"""
import matplotlib, sys
matplotlib.use("pdf")
from torchrl_multicalf.training.helpers import plot_learning_curve
root = {str(tmp_path)!r}
import os
os.makedirs(root + "/scalars/eval")
open(root + "/scalars/eval/reward.csv", "w").write("100,1.0\\n200,3.0\\n")
out = plot_learning_curve(root + "/scalars", root + "/curve.png", title="t")
print(matplotlib.get_backend(), "matplotlib.pyplot" in sys.modules, out.stat().st_size > 1000)
"""
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert proc.stdout.split() == ["pdf", "False", "True"]


def test_repo_relative(tmp_path):
    from torchrl_multicalf.training.helpers import repo_relative

    (tmp_path / "repo" / "checkpoints").mkdir(parents=True)
    inside = tmp_path / "repo" / "checkpoints" / "a.pt"
    assert repo_relative(inside, tmp_path / "repo") == "checkpoints/a.pt"
    assert repo_relative(tmp_path / "repo" / "x" / ".." / "b.pt", tmp_path / "repo") == "b.pt"
    outside = tmp_path / "elsewhere" / "a.pt"
    assert repo_relative(outside, tmp_path / "repo") == str(outside)  # as given, not resolved
    assert repo_relative("rel/a.pt", "/nonexistent-root") == "rel/a.pt"
