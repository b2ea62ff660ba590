import pytest

from torchrl_multicalf.evaluation.snapshot_table import SnapshotTable

FIELDS = ["frames", "file", "mean_return"]


def test_rows_persist_in_frame_order_and_resume(tmp_path):
    path = tmp_path / "t.csv"
    table = SnapshotTable(path, FIELDS)
    for frames in (30, 10, 20):
        table.add({"frames": str(frames), "file": f"ppo_{frames:08d}.pt", "mean_return": "-1.0"})
    assert path.read_text().splitlines()[0] == "frames,file,mean_return"
    again = SnapshotTable(path, FIELDS)
    assert [r["frames"] for r in again.rows] == ["10", "20", "30"] and again.done("ppo_00000020.pt")


def test_bad_fields_and_rows(tmp_path):
    with pytest.raises(ValueError, match="fields must include 'frames' and 'file'"):
        SnapshotTable(tmp_path / "t.csv", ["file"])
    with pytest.raises(ValueError, match="a row has the fields"):
        SnapshotTable(tmp_path / "t.csv", FIELDS).add({"frames": "1", "file": "x.pt"})
