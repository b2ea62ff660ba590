"""The one way this package writes a file it must not leave half-written: a temporary file, then a rename."""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO

__all__ = ["atomic_write"]


def atomic_write(path: str | os.PathLike, data: str | bytes | Callable[[IO[bytes]], object]) -> Path:
    """Writes ``data`` to ``path`` so that ``path`` holds either its old content or all of the new one.

    The bytes go to a temporary file beside ``path`` (same folder, so the rename stays on one file system),
    are flushed and synced, and the file is renamed over ``path`` (``os.replace``, atomic on POSIX and Windows).
    A crash, a ``KeyboardInterrupt`` or a full disk leaves no truncated ``path`` and no temporary file; a
    reader never sees a partial file. Concurrent writers of the same content are safe (the last rename wins).
    Checkpoints, snapshots, the episode cache, exported programs and every result file of the studies are
    written through it.

    Args:
        path (path-like): the destination; its folder is created if missing.
        data (str, bytes or callable): the content (``str`` is written as UTF-8), or a callable that writes to
            the binary file object it is given (e.g. ``lambda f: torch.save(obj, f)``).

    Returns:
        The destination as a :class:`~pathlib.Path`.

    Examples:
        >>> import json, os, tempfile
        >>> d = tempfile.mkdtemp()
        >>> p = atomic_write(os.path.join(d, "cell.json"), json.dumps({"mean_return": -30.1}))
        >>> json.loads(p.read_text()), sorted(os.listdir(d))
        ({'mean_return': -30.1}, ['cell.json'])
        >>> atomic_write(p, lambda f: f.write(b"[]")).read_text()
        '[]'
    """
    path = Path(path)
    if not (isinstance(data, (str, bytes)) or callable(data)):
        raise TypeError(f"data must be str, bytes or a callable writing to a binary file; got {type(data).__name__}.")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            if isinstance(data, str):
                f.write(data.encode("utf-8"))
            elif isinstance(data, bytes):
                f.write(data)
            else:
                data(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path
