"""Run held-out cells as registered, one per Hydra job; a cell already written whole is not run again.

The 144 combined cells and the 8 component cells, as two multiruns from the repository root::

    python -m studies.held_out_tasks.run_cell --multirun task=auv,robot stage=Low,Mid,High \\
        rule=calf_and,calf,multicalf_relative_lock,multicalf_relative \\
        mode=conservative,guarded,moderate,balanced,high,almost_open
    python -m studies.held_out_tasks.run_cell --multirun task=auv,robot stage=Low,Mid,High rule=base
    python -m studies.held_out_tasks.run_cell --multirun task=auv,robot rule=fallback

Each writes ``<out>/<task>-<stage>-<rule>-<mode>.json`` (``<task>-<stage>-base.json``, ``<task>-fallback.json``)
atomically: the cell's settings, per-trial returns, lengths, goals and fallback steps, the summary and the provenance
(package state read once at start, library versions, machine, wall time).
"""

from __future__ import annotations

import json
import platform
import time
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import hydra
import torch
from hydra.utils import get_original_cwd
from omegaconf import DictConfig

from studies.held_out_tasks.cells import HELD_OUT_RULES, load_components, make_cell_policy, rule_options, run_cell
from studies.held_out_tasks.registration import MODES, TASKS, TRIAL_SEEDS
from torchrl_multicalf.agents.checkpoint import library_versions
from torchrl_multicalf.atomic_write import atomic_write
from torchrl_multicalf.cli import report_errors
from torchrl_multicalf.provenance import source_state

SOURCE = source_state()


def cell_name(task: str, stage: str, rule: str, mode: str) -> str:
    """The cell's file stem.

    Examples:
        >>> cell_name("auv", "High", "calf_and", "balanced"), cell_name("auv", "Low", "base", "x")
        ('auv-High-calf_and-balanced', 'auv-Low-base')
        >>> cell_name("robot", "High", "fallback", "x")
        'robot-fallback'
    """
    if rule == "fallback":
        return f"{task}-fallback"
    if rule == "base":
        return f"{task}-{stage}-base"
    return f"{task}-{stage}-{rule}-{mode}"


def cell_is_complete(path: Path) -> bool:
    """A cell file that parses and holds every registered trial."""
    try:
        cell = json.loads(path.read_text())
    except (OSError, ValueError):
        return False
    return cell.get("seeds") == list(TRIAL_SEEDS) and len(cell.get("returns", [])) == len(TRIAL_SEEDS)


def check(cfg: DictConfig) -> None:
    if cfg.task not in TASKS:
        raise ValueError(f"task must be one of {sorted(TASKS)}; got {cfg.task!r}.")
    if cfg.rule not in (*HELD_OUT_RULES, "base", "fallback"):
        raise ValueError(f"rule must be one of {[*HELD_OUT_RULES, 'base', 'fallback']}; got {cfg.rule!r}.")
    if cfg.rule in HELD_OUT_RULES and cfg.mode not in MODES:
        raise ValueError(f"mode must be one of {list(MODES)}; got {cfg.mode!r}.")
    if cfg.stage not in ("Low", "Mid", "High"):
        raise ValueError(f"stage must be Low, Mid or High; got {cfg.stage!r}.")


@hydra.main(config_path="conf", config_name="cell", version_base="1.3")
@report_errors("held-out cell")
def main(cfg: DictConfig) -> None:
    check(cfg)
    torch.set_num_threads(1)
    root = Path(get_original_cwd())
    out = root / cfg.out / f"{cell_name(cfg.task, cfg.stage, cfg.rule, cfg.mode)}.json"
    if cell_is_complete(out):
        print(f"{out.name}: done already")
        return
    start = time.perf_counter()
    components = load_components(cfg.task, cfg.stage, root=root)
    settings: dict[str, Any] = {"task": cfg.task, "stage": cfg.stage, "rule": cfg.rule}
    if cfg.rule == "base":
        outcome = run_cell(cfg.task, components[0], acting="base")
    elif cfg.rule == "fallback":
        settings["stage"] = None
        outcome = run_cell(cfg.task, components[2], acting="fallback")
    else:
        options = rule_options(cfg.rule, cfg.task, cfg.mode)
        settings |= {"mode": cfg.mode, "budget": MODES[cfg.mode], "options": repr(options)}
        outcome = run_cell(cfg.task, make_cell_policy(cfg.rule, cfg.task, cfg.mode, components))
    cell = {
        "cell": out.stem,
        **settings,
        **outcome,
        "wall_s": time.perf_counter() - start,
        "date": datetime.now(UTC).isoformat(timespec="seconds"),
        "commit": SOURCE,
        "machine": platform.processor() or platform.machine(),
        "versions": library_versions(),
    }
    atomic_write(out, json.dumps(cell, indent=1) + "\n")
    print(f"{out.name}: {outcome['mean_return']:.2f} +- {outcome['ci95']:.2f}, goal {100 * outcome['goal_rate']:.0f}%")


if __name__ == "__main__":
    main()
