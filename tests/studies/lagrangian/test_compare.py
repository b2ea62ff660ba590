"""The stage rule as registered: nearest the published return on the published seeds, ties to the earlier snapshot."""

from studies.lagrangian.compare import nearest_stage


def test_nearest_and_ties_to_the_earlier():
    rows = [
        {"frames": "300", "published_mean_return": "-250.0"},
        {"frames": "100", "published_mean_return": "-300.0"},
        {"frames": "200", "published_mean_return": "-200.0"},
    ]
    assert nearest_stage(rows, -290.0)["frames"] == "100"
    assert nearest_stage(rows, -225.0)["frames"] == "200"  # -200 and -250 are both 25 away: the earlier
    assert nearest_stage(rows, -1000.0)["frames"] == "100"
