"""Every Hydra config composes, shares one vocabulary, and its multicalf keys match the constructors."""

from __future__ import annotations

from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

CONF = Path(__file__).resolve().parents[1] / "conf"
#: Every top-level config: the scripts' in ``conf/``, each study's in ``studies/<name>/conf/``.
CONFIG_FILES = {p.stem: p for p in [*CONF.glob("*.yaml"), *CONF.parent.glob("studies/*/conf/*.yaml")]}
CONFIGS = sorted(CONFIG_FILES)


def load(name: str):
    with initialize_config_dir(config_dir=str(CONFIG_FILES[name].parent), version_base="1.3"):
        return compose(config_name=name)


#: The top-level groups of each composed config, in order (STYLE.md: one vocabulary, grouped the same way).
GROUPS = {
    "evaluate": ["env", "agents", "cache", "multicalf", "stats", "output", "policies", "num_threads"],
    "fit_value": ["env", "loss", "optim", "network", "checkpoint"],
    "fit_value_control_cartpole": ["env", "loss", "optim", "network", "checkpoint"],
    "fit_value_control_pendulum": ["env", "loss", "optim", "network", "checkpoint"],
    "fit_value_held_out_auv": ["env", "loss", "optim", "network", "checkpoint"],
    "fit_value_held_out_robot": ["env", "loss", "optim", "network", "checkpoint"],
    "cell": ["task", "stage", "rule", "mode", "out"],
    "ppo": ["env", "collector", "loss", "constraint", "optim", "network", "logger", "checkpoint"],
    "ppo_lagrangian_cartpole": ["env", "collector", "loss", "constraint", "optim", "network", "logger", "checkpoint"],
    "ppo_lagrangian_pendulum": ["env", "collector", "loss", "constraint", "optim", "network", "logger", "checkpoint"],
    "td3": ["env", "collector", "loss", "optim", "network", "logger", "checkpoint"],
    "td3_auv": ["env", "collector", "loss", "optim", "network", "logger", "checkpoint"],
    "td3_robot": ["env", "collector", "loss", "optim", "network", "logger", "checkpoint"],
    "td3_guarded": ["env", "collector", "loss", "optim", "network", "logger", "checkpoint", "multicalf"],
    "td3_guarded_linear": ["env", "collector", "loss", "optim", "network", "logger", "checkpoint", "multicalf"],
    "verify_guarantees": ["task", "pendulum", "env", "base", "multicalf", "check", "output"],
}


def test_every_config_is_listed():
    assert sorted(GROUPS) == CONFIGS


@pytest.mark.parametrize("name", CONFIGS)
def test_composes(name):
    cfg = load(name)
    assert list(cfg) == GROUPS[name]
    # every value resolves: no missing "???" and no broken interpolation
    assert OmegaConf.missing_keys(cfg) == set()
    OmegaConf.to_container(cfg, resolve=True, throw_on_missing=True)


def test_training_configs_share_vocabulary():
    td3, ppo = load("td3"), load("ppo")
    assert list(td3) == [group for group in ppo if group != "constraint"]  # PPO's own: PPO-Lagrangian
    # the same logger and network keys; the same env and checkpoint keys apart from what one algorithm needs
    assert (
        set(td3.logger)
        == set(ppo.logger)
        == {
            "backend",
            "exp_name",
            "eval_interval",
            "eval_episodes",
            "progress_bar",
            "wandb_kwargs",
        }
    )
    assert set(td3.network) == set(ppo.network) == {"activation", "hidden_sizes"}
    assert set(td3.env) <= set(ppo.env)
    assert set(ppo.env) - set(td3.env) == {
        "normalize_observation",
        "normalizer",
        "obs_clip",
        "vecnorm_decay",
        "vecnorm_eps",
    }
    shared = {"interval", "path", "resume", "snapshot_dir", "snapshot_interval", "snapshot_start"}
    assert set(td3.checkpoint) & set(ppo.checkpoint) == shared
    assert {"device", "frames_per_batch", "total_frames"} <= set(td3.collector) & set(ppo.collector)
    for group in ("optim", "loss"):
        for key in set(td3[group]) & set(ppo[group]) - {"compile_update"}:
            assert type(td3[group][key]) is type(ppo[group][key]), (group, key)
    # optim.compile_update: PPO's is a bool; TD3's also takes "critic" (its default) and "dynamo"
    assert type(ppo.optim.compile_update) is bool and td3.optim.compile_update == "critic"


def test_every_key_is_commented():
    for path in CONFIG_FILES.values():
        lines = path.read_text().splitlines()
        body = lines[: next((i for i, line in enumerate(lines) if line.startswith("hydra:")), len(lines))]
        for line in body:
            stripped = line.strip()
            if not stripped or stripped.startswith("#") or stripped.endswith(":"):
                continue  # blank, comment, or a group header
            assert "#" in line, f"{path.name}: key without a comment: {line!r}"


# the guarded training's own keys beside the rule's (scripts/train_td3.py reads them)
GUARD_KEYS = ["enabled", "mode", "alternative", "value", "base_reduce", "goal_center", "goal_half_widths"]
_GUARDED = [*GUARD_KEYS[:5], "p_relax", "decay", "nu", "coins", "seed", *GUARD_KEYS[5:]]

#: Every config's ``multicalf`` block, its keys in order (``None``: the config has no block).
MULTICALF_KEYS = {
    "evaluate": [
        "p_relax",
        "decay",
        "budget",
        "nu",
        "improvement",
        "monotone_guard",
        "coins",
        "seed",
        "goal_lock",
        "comparator",
        "acceptance",
        "value_clip",
    ],
    "fit_value": None,
    "fit_value_control_cartpole": None,
    "fit_value_control_pendulum": None,
    "fit_value_held_out_auv": None,
    "fit_value_held_out_robot": None,
    "cell": None,
    "ppo": None,
    "ppo_lagrangian_cartpole": None,
    "ppo_lagrangian_pendulum": None,
    "td3": None,
    "td3_auv": None,
    "td3_robot": None,
    "td3_guarded": _GUARDED,
    "td3_guarded_linear": _GUARDED,
    "verify_guarantees": ["p_relax", "decay", "nu", "improvement", "coins", "seed"],
}


def test_every_config_has_its_multicalf_keys_listed():
    assert sorted(MULTICALF_KEYS) == CONFIGS


def test_guard_keys_are_read_by_the_guarded_training():
    import re

    source = (CONF.parent / "scripts" / "train_td3.py").read_text()
    assert [k for k in GUARD_KEYS if not re.search(rf"\bm\.{k}\b", source)] == []  # m = cfg.multicalf there


@pytest.mark.parametrize("name", CONFIGS)
def test_multicalf_keys_are_the_options_and_the_scripts(name):
    from torchrl_multicalf.modules.options import CONFIG_KEYS, MultiCALFOptions

    cfg = load(name)
    if MULTICALF_KEYS[name] is None:
        assert "multicalf" not in cfg
        return
    m = cfg.multicalf
    assert list(m) == MULTICALF_KEYS[name]
    # what the rule does not read is exactly what the guarded training script reads, and nothing else
    script_keys = [k for k in m if k not in CONFIG_KEYS]
    # (evaluate reads goal_lock itself: it builds the module's goal_key from it and env.goal_box)
    expected = GUARD_KEYS if name.startswith("td3_guarded") else ["goal_lock"] if name == "evaluate" else []
    assert script_keys == expected
    options = MultiCALFOptions.from_mapping(m)
    assert options.relax.p_relax == m.p_relax and options.nu == m.nu
    if m.get("budget") is None:
        assert options.relax.decay == m.decay
    if "improvement" in m:
        assert options.improvement == m.improvement
    if "monotone_guard" in m:
        assert options.monotone_guard is m.monotone_guard
    assert options.coins == m.coins  # one name, one meaning: multicalf.coins says what multicalf.seed seeds
    assert (options.seed if m.coins == "seed" else options.generator.initial_seed()) == m.seed


def test_pairs_sweep_names_shipped_ladder_files():
    """conf/sweep/pairs.yaml (the pre-registered map) lists 7 TD3 and 5 PPO files, all in the ladder manifest."""
    import csv

    sweep = OmegaConf.load(CONF / "sweep" / "pairs.yaml")
    params = sweep.hydra.sweeper.params
    base, alt = (str(params[k]).split(",") for k in ("agents.base", "agents.alt"))
    ladder = CONF.parent / "checkpoints" / "hopper-v5" / "ladder"
    with open(ladder / "manifest.csv", newline="") as f:
        manifest = {row["file"]: row for row in csv.DictReader(f)}
    assert [manifest[Path(p).name]["frames"] for p in base] == [str(f) for f in range(300_000, 600_001, 50_000)]
    assert [manifest[Path(p).name]["algo"] for p in alt] == ["ppo"] * 5
    assert [int(manifest[Path(p).name]["frames"]) // 100_000 for p in alt] == [2, 4, 6, 8, 10]
    assert str(params["agents.swap"]) == "false,true"
