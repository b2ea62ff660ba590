"""A CSV of a training run's snapshots evaluated one by one: resumable, each row written atomically."""

from __future__ import annotations

import csv
import io
import os
from collections.abc import Sequence
from pathlib import Path

from torchrl_multicalf.atomic_write import atomic_write

__all__ = ["SnapshotTable"]


class SnapshotTable:
    """The rows of ``path`` (one per snapshot file, kept in frame order), to which an evaluation adds one at a time.

    Each :meth:`add` rewrites the whole file atomically, so a killed evaluation leaves every finished row and no
    partial one, and the next run skips the files already in it (:meth:`done`).

    Args:
        path (path-like): the CSV.
        fields (sequence of str): its columns; ``"frames"`` and ``"file"`` among them.

    Examples:
        >>> import tempfile
        >>> path = Path(tempfile.mkdtemp()) / "snapshots.csv"
        >>> table = SnapshotTable(path, ["frames", "file", "mean_return"])
        >>> table.add({"frames": "20", "file": "td3_00000020.pt", "mean_return": "-1.5"})
        >>> table.add({"frames": "10", "file": "td3_00000010.pt", "mean_return": "-3.0"})
        >>> again = SnapshotTable(path, ["frames", "file", "mean_return"])   # read back: in frame order
        >>> [r["frames"] for r in again.rows], again.done("td3_00000010.pt"), again.done("td3_00000030.pt")
        (['10', '20'], True, False)
    """

    def __init__(self, path: str | os.PathLike, fields: Sequence[str]) -> None:
        if "frames" not in fields or "file" not in fields:
            raise ValueError(f"fields must include 'frames' and 'file'; got {list(fields)}.")
        self.path, self.fields = Path(path), list(fields)
        self.rows: list[dict[str, str]] = []
        if self.path.is_file():
            with open(self.path, newline="") as f:
                self.rows = sorted(csv.DictReader(f), key=lambda r: int(r["frames"]))

    def done(self, file: str) -> bool:
        """Whether ``file`` has its row."""
        return any(row["file"] == file for row in self.rows)

    def add(self, row: dict[str, str]) -> None:
        """Adds ``row`` (its keys are the fields) and writes the file."""
        if sorted(row) != sorted(self.fields):
            raise ValueError(f"a row has the fields {sorted(self.fields)}; got {sorted(row)}.")
        self.rows = sorted([*self.rows, row], key=lambda r: int(r["frames"]))
        buffer = io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=self.fields)
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write(self.path, buffer.getvalue())
