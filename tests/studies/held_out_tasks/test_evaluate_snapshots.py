from studies.held_out_tasks.evaluate_snapshots import stopping_met


def test_stopping_rule_needs_a_run_of_snapshots_at_the_high_stage():
    rows = [{"frames": str(f), "mean_return": str(r)} for f, r in [(10, -9.0), (20, -1.0), (30, -2.0), (40, -3.0)]]
    assert stopping_met(rows, -3.0, 2) == 30  # 20 and 30 in a row
    assert stopping_met(rows, -1.0, 2) is None  # a single snapshot is not a run
    assert stopping_met(list(reversed(rows)), -3.0, 3) == 40  # in frame order, whatever the file order
