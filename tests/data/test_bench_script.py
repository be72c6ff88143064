"""Smoke run of scripts/bench/data.py with tiny sizes, through its own entry point."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


@pytest.mark.slow
def test_bench_data_runs_and_reports(tmp_path: Path) -> None:
    out = tmp_path / "bench"
    overrides = [
        "sizes_gb=[0.002,0.004]",
        "workers=[0,1]",
        "templates=2",
        "episode_length=20",
        "image_size=32",
        "sample_batches=5",
        "h5_batches=1",
        f"out={out}",
        f"hydra.run.dir={tmp_path / 'hydra'}",
    ]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "bench" / "data.py"), *overrides],
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "| memory-mapped demo buffer | warm (" in proc.stdout
    results = json.loads((out / "results.json").read_text())
    assert [(r["workers"], r["frames"] > 0) for r in results["conversion"]] == [
        (0, True),
        (1, True),
    ] * 2
    assert set(results["sampling"]) == {"buffer_warm", "buffer_cold", "h5py_warm", "h5py_cold"}
    assert not list(out.glob("src_*")) and not (out / "template").exists()  # generated data removed
