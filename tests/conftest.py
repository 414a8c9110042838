"""Fixtures shared by the reliability tests: one tiny recorded sensor log per session."""

from pathlib import Path

import pytest


@pytest.fixture(scope="session")
def tiny_log(tmp_path_factory) -> Path:
    """A 0.5 s sensor log of the smoke scenario (6 frames), recorded once per session through the real CLI."""
    from testbed.cli import main

    log_dir = tmp_path_factory.mktemp("tiny_log") / "log"
    assert main(["record", "smoke", "--max-duration", "0.5", "--out", str(log_dir)]) == 0
    return log_dir
