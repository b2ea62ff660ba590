"""export_training.py: a run and its resumed part merged into one set of CSV logs and one curve."""

from __future__ import annotations


def _run(root, rows):
    scalars = root / "td3_Hopper-v5" / "scalars"
    for name, text in rows.items():
        (scalars / name).parent.mkdir(parents=True, exist_ok=True)
        (scalars / name).write_text(text)
    return root


def test_resumed_part_is_appended_after_the_last_frame(tmp_path, script_runner):
    first = _run(tmp_path / "a", {"eval/reward.csv": "25000,37.5\n50000,175.0\n", "time/fps.csv": "1000,40.0\n"})
    # the resumed run starts from the checkpoint at 50k: a row at or before it is a repeat and is dropped
    second = _run(
        tmp_path / "b",
        {"eval/reward.csv": "50000,170.0\n75000,229.0\n", "train/q_loss.csv": "51000,2.5\n"},
    )
    out = tmp_path / "out"
    script_runner("export_training.py", str(first), "td3", "--resumed", str(second), "--out", str(out))
    assert (out / "scalars" / "eval" / "reward.csv").read_text() == "25000,37.5\n50000,175.0\n75000,229.0\n"
    assert (out / "scalars" / "time" / "fps.csv").read_text() == "1000,40.0\n"
    assert (out / "scalars" / "train" / "q_loss.csv").read_text() == "51000,2.5\n"
    assert (out / "learning_curve.png").stat().st_size > 0
