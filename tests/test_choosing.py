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
