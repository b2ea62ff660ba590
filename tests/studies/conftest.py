"""The study runners' tests use the scripts' runner (``python -m studies.NAME.RUNNER`` in the test process)."""

from tests.scripts.conftest import script_runner  # noqa: F401
