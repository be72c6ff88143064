"""Running the scripts as a user does: a fresh interpreter in the repository root."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run_script(*args: str, ok: bool = True, timeout: int = 900) -> subprocess.CompletedProcess:
    """``python ARGS...`` from the repository root; with ``ok``, a non-zero exit fails the test
    with the end of both streams."""
    proc = subprocess.run(
        [sys.executable, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    if ok:
        assert proc.returncode == 0, f"{args[0]}:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


@pytest.fixture
def run_script() -> Callable[..., subprocess.CompletedProcess]:
    """:func:`_run_script`."""
    return _run_script
