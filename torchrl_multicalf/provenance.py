"""What code produced a result: the package tree's hash, and the git commit with what differed from it."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path
from typing import Any

__all__ = ["PACKAGE_DIR", "package_tree_sha256", "source_state"]

#: The installed package's folder (a checkout's ``torchrl_multicalf/`` or site-packages').
PACKAGE_DIR = Path(__file__).resolve().parent


def package_tree_sha256(package_dir: str | Path = PACKAGE_DIR) -> str:
    """The SHA-256 of every ``.py`` file of the package (relative paths and contents, in path order).

    Two trees with the same code give the same hash whatever their commit, install or checkout; any change to any
    module changes it (an uncommitted one included).

    Examples:
        >>> len(package_tree_sha256()), package_tree_sha256() == package_tree_sha256()
        (64, True)
    """
    root = Path(package_dir)
    digest = hashlib.sha256()
    for path in sorted(root.rglob("*.py")):
        digest.update(str(path.relative_to(root)).encode() + b"\0")
        digest.update(path.read_bytes() + b"\0")
    return digest.hexdigest()


def _git(args: list[str], cwd: Path) -> str | None:
    try:
        out = subprocess.run(["git", *args], cwd=cwd, capture_output=True, text=True, check=True, timeout=30)
    except (OSError, subprocess.SubprocessError):
        return None
    return out.stdout


def source_state(package_dir: str | Path = PACKAGE_DIR) -> dict[str, Any]:
    """The provenance record of a result: the package tree's hash, the commit, and the package files that differ.

    ``package_sha256`` (:func:`package_tree_sha256`) identifies the code that ran, committed or not. In a git
    checkout, ``head`` is the commit and ``changed_from_head`` lists every file of the package that differs from
    it or is untracked (``git status --porcelain``, the whole package: envs, controllers, agents and all); outside
    one (a wheel install) both are ``None``.

    Examples:
        >>> state = source_state()
        >>> sorted(state), state["package_sha256"] == package_tree_sha256()
        (['changed_from_head', 'head', 'package_sha256'], True)
    """
    root = Path(package_dir)
    head = _git(["rev-parse", "HEAD"], root)
    changed = None
    if head is not None:
        status = _git(["status", "--porcelain", "--untracked-files=all", "--", "."], root) or ""
        changed = sorted(line[3:] for line in status.splitlines() if line.strip())
    return {
        "package_sha256": package_tree_sha256(root),
        "head": None if head is None else head.strip(),
        "changed_from_head": changed,
    }
