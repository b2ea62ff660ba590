"""The training scripts with their compiled defaults (optim.compile_update, collector.compile_policy): training,
resuming, and what a run prints (its evaluations, where its results went, no third-party warnings)."""

from __future__ import annotations

import math
import re
from pathlib import Path

import pytest
import torch

from torchrl_multicalf.agents.checkpoint import read_checkpoint

from .conftest import script_error, train_and_resume
from .test_train_scripts import PPO_LR, PPO_TINY, TD3_TINY, scalars

pytestmark = pytest.mark.mujoco

# conf/ppo.yaml's layout and speed options: the policy normaliser, 2 workers, compiled collection and step; the
# resumed run collects eagerly (the collection policy holds no training state; each compile of it costs a worker
# 10-25 s here), its compiled step continues the annealing
PPO_COMPILED = [*PPO_TINY, "env.normalizer=policy", "collector.workers=2", "optim.compile_update=true"]
COMPILED_COLLECTION = ("collector.compile_policy=true",)


# a Python warning (``file:line: FooWarning: ...``) or a torch log warning/error line (``W1217 22:38:37.798 ...``)
WARNING_LINE = re.compile(r"\w+Warning: |^[WE]\d{4} ")


def says_where_its_results_went(root: Path, algo: str, frames: int) -> None:
    """Run a (conf/<algo>.yaml's compiled defaults) logged its evaluations and a summary, and printed no warning."""
    run = root / "a"
    stdout, stderr = (root / "a.stdout").read_text(), (root / "a.stderr").read_text()
    mean, std = read_checkpoint(run / f"{algo}.pt")["train_state"]["eval_history"][-1][1:]
    summary = [
        f"run folder: {run}",
        f"final checkpoint: {run}/{algo}.pt ({frames} frames)",
        f"last evaluation: return {mean:.1f} +/- {std:.1f} at {frames} frames",
        f"learning curve: {run}/learning_curve.png",
    ]
    evaluation = f"evaluation at {frames} frames: return {mean:.1f} +/- {std:.1f} (2 episodes)"
    last = stdout.splitlines()[-4:]
    assert last[0].endswith(f"[__main__][INFO] - {summary[0]}") and last[1:] == summary[1:]
    assert f"[torchrl_multicalf.training.loop][INFO] - {evaluation}" in stdout  # the loop logs it
    # Hydra's job log holds what the console shows (it was empty)
    log = (run / f"train_{algo}.log").read_text()
    assert evaluation in log and "\n".join(summary) in log
    assert [line for line in stderr.splitlines() if WARNING_LINE.search(line)] == []


def test_ppo_compiled_anneals_resumes_and_reports(tmp_path):
    # PPO_COMPILED is conf/ppo.yaml's default layout: run a is also what a user's first short run prints
    ppo_compiled = train_and_resume(
        "train_ppo.py",
        *PPO_COMPILED,
        root=tmp_path,
        frames=256,
        then=512,
        first=COMPILED_COLLECTION,
        fresh_process=True,
    )
    says_where_its_results_went(ppo_compiled, "ppo", 256)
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


def test_td3_compiled_trains_resumes_and_reports(tmp_path):
    # the default, optim.compile_update=critic, end to end; the script hands the option to TD3Update unchanged, and
    # true / dynamo are tested there (tests/training/test_td3_update.py: compile once, follow eager, two updates)
    defaults = [o for o in TD3_TINY if not o.startswith("optim.compile_update")]  # conf/td3.yaml's critic step
    train_and_resume("train_td3.py", *defaults, root=tmp_path, frames=200, then=400, fresh_process=True)
    says_where_its_results_went(tmp_path, "td3", 200)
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
