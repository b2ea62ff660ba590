"""The single-policy episode cache: keyed by the checkpoint's content and every env setting, read back, rewritten."""

from __future__ import annotations

import hashlib
import json
import logging

from torchrl_multicalf.agents.checkpoint import sha256_of
from torchrl_multicalf.evaluation.episode_cache import cache_file, cached_episodes

SETTINGS = {
    "env": "Hopper-v5",
    "seed": 1,
    "num_envs": 100,
    "max_episode_steps": 1000,
    "batch_mode": "vector",
    "versions": {"torch": "2.13.0", "mujoco": "4.1.0"},
}
EPISODES = {"returns": [1.0, 2.0], "lengths": [3, 4], "falls": [True, False], "finished": [True, True]}


def test_the_key(tmp_path):
    (tmp_path / "a.pt").write_bytes(b"weights")
    key = json.dumps({"sha256": sha256_of(tmp_path / "a.pt"), **SETTINGS}, sort_keys=True)
    expected = tmp_path / "cache" / f"{hashlib.sha256(key.encode()).hexdigest()[:24]}.json"
    assert cache_file(tmp_path / "cache", tmp_path / "a.pt", **SETTINGS) == expected
    assert cache_file(str(tmp_path / "cache"), str(tmp_path / "a.pt"), **SETTINGS) == expected
    others = {
        cache_file(tmp_path, tmp_path / "a.pt", **{**SETTINGS, k: v})
        for k, v in [
            ("env", "Walker2d-v5"),
            ("seed", 2),
            ("num_envs", 30),
            ("max_episode_steps", 500),
            ("batch_mode", "parallel"),
            ("versions", {"torch": "2.13.0", "mujoco": "3.3.0"}),
        ]
    }
    assert len(others) == 6 and expected.name not in {p.name for p in others}
    (tmp_path / "b.pt").write_bytes(b"other weights")
    assert cache_file(tmp_path / "cache", tmp_path / "b.pt", **SETTINGS) != expected


def test_run_once_then_read_back(tmp_path, caplog):
    path = tmp_path / "cache" / "x.json"
    calls = []

    def run():
        calls.append(1)
        return EPISODES

    log = logging.getLogger("test_episode_cache")
    with caplog.at_level(logging.INFO, logger="test_episode_cache"):
        assert cached_episodes(path, "ckpt.pt", run, log=log) == EPISODES
        assert json.loads(path.read_text()) == {"checkpoint": "ckpt.pt", "episodes": EPISODES}
        assert caplog.messages == []
        assert cached_episodes(path, "ckpt.pt", run, log=log) == EPISODES
    assert len(calls) == 1
    assert caplog.messages == [f"single-policy episodes of ckpt.pt read from {path}"]
    assert [p.name for p in path.parent.iterdir()] == ["x.json"]  # no temporary file left


def test_a_cache_without_the_finished_flag_is_run_again(tmp_path):
    path = tmp_path / "x.json"
    old = {k: v for k, v in EPISODES.items() if k != "finished"}
    path.write_text(json.dumps({"checkpoint": "ckpt.pt", "episodes": old}))
    assert cached_episodes(path, "ckpt.pt", lambda: EPISODES) == EPISODES
    assert json.loads(path.read_text())["episodes"] == EPISODES


def test_default_versions_include_mujoco(tmp_path):
    import mujoco

    (tmp_path / "a.pt").write_bytes(b"weights")
    settings = {k: v for k, v in SETTINGS.items() if k != "versions"}
    default = cache_file(tmp_path, tmp_path / "a.pt", **settings)
    from torchrl_multicalf.agents.checkpoint import library_versions

    explicit = {**library_versions(), "mujoco": mujoco.__version__}
    assert default == cache_file(tmp_path, tmp_path / "a.pt", **settings, versions=explicit)
