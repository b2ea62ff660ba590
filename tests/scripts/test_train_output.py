"""What a training run prints: its evaluations, where its results went, and no third-party warnings (Hopper-v5)."""

from __future__ import annotations

import re

import pytest

from torchrl_multicalf.agents.checkpoint import read_checkpoint

from .test_train_scripts import PPO_TINY, TD3_TINY

pytestmark = pytest.mark.mujoco

# conf/td3.yaml's and conf/ppo.yaml's compiled defaults (critic step; PPO step and 2 workers' compiled policies)
COMPILED = {
    "td3": [o for o in TD3_TINY if not o.startswith("optim.compile_update")],
    "ppo": [o for o in PPO_TINY if not o.startswith(("optim.compile_update", "collector.compile_policy"))],
}
FRAMES = {"td3": 200, "ppo": 256}
# a Python warning (``file:line: FooWarning: ...``) or a torch log warning/error line (``W1217 22:38:37.798 ...``)
WARNING_LINE = re.compile(r"\w+Warning: |^[WE]\d{4} ")


@pytest.mark.parametrize("algo", ["td3", "ppo"])
def test_a_short_run_says_where_its_results_went_and_prints_no_warning(tmp_path, script_runner, algo):
    run = tmp_path / "run"
    proc = script_runner(
        f"train_{algo}.py", *COMPILED[algo], f"collector.total_frames={FRAMES[algo]}", f"hydra.run.dir={run}"
    )
    mean, std = read_checkpoint(run / f"{algo}.pt")["train_state"]["eval_history"][-1][1:]
    summary = [
        f"run folder: {run}",
        f"final checkpoint: {run}/{algo}.pt ({FRAMES[algo]} frames)",
        f"last evaluation: return {mean:.1f} +/- {std:.1f} at {FRAMES[algo]} frames",
        f"learning curve: {run}/learning_curve.png",
    ]
    evaluation = f"evaluation at {FRAMES[algo]} frames: return {mean:.1f} +/- {std:.1f} (2 episodes)"
    last = proc.stdout.splitlines()[-4:]
    assert last[0].endswith(f"[__main__][INFO] - {summary[0]}") and last[1:] == summary[1:]
    assert f"[torchrl_multicalf.experiments.training_loop][INFO] - {evaluation}" in proc.stdout  # the loop logs it
    # Hydra's job log holds what the console shows (it was empty)
    log = (run / f"train_{algo}.log").read_text()
    assert evaluation in log and "\n".join(summary) in log
    assert [line for line in proc.stderr.splitlines() if WARNING_LINE.search(line)] == []
