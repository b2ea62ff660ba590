"""Fail if an executed tutorial ran past its time budget (reads sphinx-gallery's computation times).

Run after ``sphinx-build``: ``python docs/check_tutorial_times.py``. A tutorial that was not executed in this build
(sphinx-gallery skips unchanged ones in an incremental build) is reported, not checked; CI builds from a clean
checkout, where every tutorial runs.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
#: seconds per tutorial on a 2-core CPU machine (the measured times are about a third of these)
BUDGETS = {
    "tutorial_01_quickstart": 60,
    "tutorial_02_transform": 60,
    "tutorial_03_hopper": 240,
    "tutorial_04_sweeps": 180,
    "tutorial_05_guarantees": 120,
    "tutorial_06_bring_your_own": 60,
    "tutorial_07_sb3": 120,
    "tutorial_08_guarded_training": 120,
}


def main() -> int:
    table = (HERE / "auto_tutorials" / "sg_execution_times.rst").read_text()
    times = {
        name: int(m) * 60 + float(s)
        for name, m, s in re.findall(r"``(?:tutorials/)?(\w+)\.py``\)\s*\n\s*- (\d+):(\d+\.\d+)", table)
    }
    failed = False
    for name, budget in BUDGETS.items():
        if name not in times:
            print(f"{name}: not executed in this build")
        elif times[name] > budget:
            print(f"{name}: {times[name]:.1f} s, over its budget of {budget} s")
            failed = True
        else:
            print(f"{name}: {times[name]:.1f} s (budget {budget} s)")
    unknown = set(times) - set(BUDGETS)
    if unknown:
        print(f"tutorials without a budget: {sorted(unknown)}; add them to BUDGETS")
        failed = True
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
