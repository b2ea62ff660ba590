"""The Lagrangian study's registration, pinned: a change after a trained policy was evaluated fails here."""

from studies.lagrangian import registration as r


def test_seeds():
    assert r.PUBLISHED_SEEDS == tuple(range(42, 142)) and r.TRIAL_SEEDS == tuple(range(20260801, 20260901))


def test_comparisons_and_margin():
    assert (r.COMPARED_RULE, r.COMPARED_MODE, r.MARGIN_FRACTION) == ("calf_and", "balanced", 0.1)


def test_tasks_and_published_rows():
    assert {name: (t.config, t.seed) for name, t in r.TASKS.items()} == {
        "pendulum": ("ppo_lagrangian_pendulum", 0),
        "cartpole": ("ppo_lagrangian_cartpole", 0),
    }
    assert r.TASKS["pendulum"].published == {"Low": (-1147.6, 0.0), "Mid": (-360.2, 0.7), "High": (-273.8, 1.0)}
    assert r.TASKS["cartpole"].published == {"Low": (-1118.5, 0.97), "Mid": (-873.9, 0.96), "High": (-557.3, 1.0)}
