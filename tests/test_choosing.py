"""docs/choosing.md's recommended configuration runs as written, with the public API only."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_recommended_configuration_runs(capsys, monkeypatch, tmp_path):
    text = (ROOT / "docs" / "choosing.md").read_text()
    (block,) = re.findall(r"### The recommended configuration, in full.*?```python\n(.*?)```", text, flags=re.S)
    assert "torchrl_multicalf.experiments" not in block  # the public API only
    monkeypatch.chdir(tmp_path)
    namespace = {"__name__": "__choosing__"}
    exec(compile(block, "docs/choosing.md", "exec"), namespace)
    line = capsys.readouterr().out.strip()
    match = re.fullmatch(r"return (-?[0-9.]+), goal at the end ([0-9.]+), base actions ([0-9.]+) per episode", line)
    assert match, line
    rollout = namespace["rollout"]
    assert rollout.shape == (8, 200)
    # the goal lock: inside the goal box the fallback acts
    assert not (rollout["in_goal"] & rollout["multicalf", "use_base"]).any()
    assert float(match.group(3)) > 0


def test_the_walkthroughs_recommended_command_runs(tmp_path):
    # docs/choosing.md's recommended configuration on the command line (a shipped SB3 PPO base stands in for the
    # walkthrough's own TD3, 4 episodes): every key it sets exists, and the combination keeps the goal
    from tests.scripts.conftest import run_script

    run_script(
        "evaluate.py",
        "env.name=Pendulum-v1",
        "env.max_episode_steps=200",
        "env.num_envs=4",
        "agents.base=shipped:control_tasks/pendulum/ppo_high_60000_steps.zip",
        "agents.alt=controller:energy_swing_up",
        "agents.alt_value=shipped:fallback_values/pendulum_energy_swing_up_value.pt",
        "env.goal_box=[[1,0,0],[0.05,0.05,0.3]]",
        "multicalf.goal_lock=true",
        "multicalf.nu=0.015502",
        "multicalf.comparator=calf",
        "multicalf.acceptance=and",
        "multicalf.value_clip=0",
        "multicalf.p_relax=1",
        "multicalf.budget=100",
        "multicalf.coins=seed",
        "output.figures=false",
        "output.progress_bar=false",
        f"hydra.run.dir={tmp_path}",
    )
    import json

    rows = json.loads((tmp_path / "results.json").read_text())["rows"]
    combined = next(r for r in rows if r["policy"] == "Multi-CALF")
    assert combined["goal_rate"] == 1.0
