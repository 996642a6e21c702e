"""The hand-written type stub of the extension matches the extension (mypy's stubtest)."""

import subprocess
import sys

import pytest


def test_core_stub_matches_runtime():
    pytest.importorskip("mypy", reason="mypy is part of the test extras")
    r = subprocess.run(
        [sys.executable, "-m", "mypy.stubtest", "eittrack_rs._core"],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
