"""The training scripts with their compiled defaults (optim.compile_update, collector.compile_policy)."""

from __future__ import annotations

import math

import pytest
import torch

from torchrl_multicalf.agents.checkpoint import read_checkpoint

from .conftest import script_error, train_and_resume
from .test_train_scripts import PPO_LR, PPO_TINY, TD3_TINY, scalars

pytestmark = pytest.mark.mujoco

# conf/ppo.yaml's layout and speed options: the policy normaliser, 2 workers, compiled collection and step
PPO_COMPILED = [
    *PPO_TINY,
    "env.normalizer=policy",
    "collector.workers=2",
    "collector.compile_policy=true",
    "optim.compile_update=true",
]


@pytest.fixture(scope="module")
def ppo_compiled(tmp_path_factory):
    return train_and_resume(
        "train_ppo.py", *PPO_COMPILED, root=tmp_path_factory.mktemp("ppo_compiled"), frames=256, then=512
    )


def test_ppo_compiled_anneals_and_resumes(ppo_compiled):
    exp = "ppo_Hopper-v5"
    # the compiled step reads the annealed rate (a float32 tensor in the optimiser): lr * (1 - u / 16), u = 7, 15
    lr = scalars(ppo_compiled / "a", exp, "train/lr")
    assert [s for s, _ in lr] == [128, 256]
    assert [v for _, v in lr] == pytest.approx([PPO_LR * 9 / 16, PPO_LR / 16], rel=1e-6)
    a = read_checkpoint(ppo_compiled / "a" / "ppo.pt", algo="ppo")
    group = a["train_state"]["optim"]["param_groups"][0]
    assert isinstance(group["lr"], torch.Tensor) and float(group["lr"]) == pytest.approx(PPO_LR / 16, rel=1e-6)
    assert all(math.isfinite(v) for _, v in scalars(ppo_compiled / "a", exp, "train/loss_critic"))
    # resumed: 16 more updates, the annealing over the new 32, Adam's step counters continued
    b = read_checkpoint(ppo_compiled / "b" / "ppo.pt", algo="ppo")
    assert (a["train_state"]["updates"], b["train_state"]["updates"]) == (16, 32)
    lr_b = scalars(ppo_compiled / "b", exp, "train/lr")
    assert [v for _, v in lr_b[2:]] == pytest.approx([PPO_LR * 9 / 32, PPO_LR / 32], rel=1e-6)
    step_a = next(iter(a["train_state"]["optim"]["state"].values()))["step"]
    step_b = next(iter(b["train_state"]["optim"]["state"].values()))["step"]
    assert (int(step_a), int(step_b)) == (16, 32)


def test_td3_compiled_trains_and_resumes(tmp_path):
    # the default, optim.compile_update=critic, end to end; the script hands the option to TD3Update unchanged, and
    # true / dynamo are tested there (tests/experiments/test_td3_update.py: compile once, follow eager, two updates)
    train_and_resume("train_td3.py", *TD3_TINY, "optim.compile_update=critic", root=tmp_path, frames=200, then=400)
    a = read_checkpoint(tmp_path / "a" / "td3.pt", algo="td3")
    b = read_checkpoint(tmp_path / "b" / "td3.pt", algo="td3")
    assert (a["train_state"]["updates"], b["train_state"]["updates"]) == (200, 400)
    # every update reached the optimisers: 400 critic steps, 200 actor steps (policy_update_delay=2)
    critic_steps = [int(s["step"]) for s in b["train_state"]["opt_critic"]["state"].values()]
    actor_steps = [int(s["step"]) for s in b["train_state"]["opt_actor"]["state"].values()]
    assert set(critic_steps) == {400} and set(actor_steps) == {200}
    q_loss = scalars(tmp_path / "b", "td3_Hopper-v5", "train/q_loss")
    assert [s for s, _ in q_loss] == [100, 200, 300, 400] and all(math.isfinite(v) for _, v in q_loss)
    # the soft target update ran inside the actor step: the targets moved between the two checkpoints
    before, after = a["train_state"]["loss"], b["train_state"]["loss"]
    targets = [k for k in after if k.startswith("target_") and k.endswith(("weight", "bias"))]  # not action bounds
    assert len(targets) == 12 and not any(torch.equal(before[k], after[k]) for k in targets)


def test_td3_bad_compile_update(tmp_path):
    stderr = script_error("train_td3.py", *TD3_TINY, "optim.compile_update=actor", f"hydra.run.dir={tmp_path}")
    assert "optim.compile_update must be true, false, critic or dynamo; got 'actor'." in stderr
