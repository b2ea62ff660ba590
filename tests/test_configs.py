"""Every Hydra config composes, shares one vocabulary, and its multicalf keys match the constructors."""

from __future__ import annotations

import inspect
from pathlib import Path

import pytest
from hydra import compose, initialize_config_dir

from torchrl_multicalf import GeometricRelax, MultiCALFModule

CONF = Path(__file__).resolve().parents[1] / "conf"
CONFIGS = sorted(p.stem for p in CONF.glob("*.yaml"))


def load(name: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose(config_name=name)


@pytest.mark.parametrize("name", CONFIGS)
def test_composes(name):
    cfg = load(name)
    assert "env" in cfg


def test_training_configs_share_vocabulary():
    td3, ppo = load("td3"), load("ppo")
    groups = ["env", "collector", "optim", "network", "loss", "logger", "checkpoint"]
    for cfg in (td3, ppo):
        assert all(g in cfg for g in groups)
    for group in ("logger", "checkpoint", "network"):
        shared = set(td3[group]) & set(ppo[group])
        assert shared >= {"backend", "exp_name", "eval_interval", "eval_episodes"} if group == "logger" else shared


def test_every_key_is_commented():
    for path in CONF.glob("*.yaml"):
        lines = path.read_text().splitlines()
        body = lines[: next((i for i, line in enumerate(lines) if line.startswith("hydra:")), len(lines))]
        for line in body:
            stripped = line.strip()
            if not stripped or stripped.startswith("#") or stripped.endswith(":"):
                continue  # blank, comment, or a group header
            assert "#" in line, f"{path.name}: key without a comment: {line!r}"


def test_multicalf_keys_match_constructor():
    cfg = load("evaluate")
    allowed = set(inspect.signature(MultiCALFModule).parameters) | set(inspect.signature(GeometricRelax).parameters)
    allowed |= {"seed"}  # seeds the generator argument
    assert set(cfg.multicalf) <= allowed, set(cfg.multicalf) - allowed
