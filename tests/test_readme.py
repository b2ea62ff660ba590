"""The README's usage example runs verbatim."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.mujoco
def test_readme_usage_block_runs(monkeypatch, capsys, tmp_path):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "README has no python example"
    monkeypatch.chdir(tmp_path)  # not the repository: shipped_checkpoint finds the files from anywhere
    namespace = {"__name__": "__readme__"}
    exec(compile(blocks[0], "README.md", "exec"), namespace)
    # one line per collector batch (800 frames in batches of 400), each the fraction of base actions
    lines = capsys.readouterr().out.splitlines()
    assert len(lines) == 2, lines
    fractions = [float(re.fullmatch(r"tensor\(([0-9.e-]+)\)", line).group(1)) for line in lines]
    assert all(0.0 <= f <= 1.0 for f in fractions)
    batch = namespace["batch"]  # the last batch: 4 envs x 100 steps
    assert batch.shape == (4, 100)
    use_base = batch["multicalf", "use_base"]
    assert fractions[-1] == pytest.approx(float(use_base.float().mean()), abs=5e-5)  # printed with 4 decimals
    # the diagnostics are tensordict entries: the executed action is the chosen branch's
    expected = torch.where(use_base, batch["multicalf", "action_base"], batch["multicalf", "action_alt"])
    assert torch.equal(batch["action"], expected)


def test_readme_usage_block_imports_only_what_it_uses():
    import ast

    block = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)[0]
    tree = ast.parse(block)
    imported = {
        alias.asname or alias.name.split(".")[0]
        for node in ast.walk(tree)
        if isinstance(node, (ast.Import, ast.ImportFrom))
        for alias in node.names
    }
    used = {node.id for node in ast.walk(tree) if isinstance(node, ast.Name)}
    assert imported - used == set()


def test_the_docs_landing_page_shows_the_readme_example():
    # the landing page's quickstart is the README's example, which the test above runs
    readme = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), flags=re.S)[0]
    landing = re.findall(r"```python\n(.*?)```", (ROOT / "docs" / "index.md").read_text(), flags=re.S)
    assert landing == [readme]
