"""``scripts/bench/serving.py`` through its entry point with tiny settings (a subprocess, as users
run it): both kinds of inference are timed and the table and JSON are written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow  # spawns a worker per mode, each importing the models: ~30-60 s on 2 cores
def test_bench_serving_smoke(tmp_path: Path) -> None:
    out = tmp_path / "serving"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts/bench/serving.py"), "workers=[1]", "requests=2",
         "threads=1", "device=cpu", f"out={out}"],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    rows = json.loads((out / "bench_serving.json").read_text())
    assert [(r["mode"], r["workers"]) for r in rows] == [("local", 1), ("server", 1)]
    assert all(r["requests_per_s"] > 0 and r["latency_ms"] > 0 for r in rows)
    assert rows[1]["avg_batch_size"] == 1.0 and rows[1]["device"] == "cpu"
    assert (out / "bench_serving.md").read_text().strip() in proc.stdout


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_bench_serving_evaluation_loop_smoke(tmp_path: Path) -> None:
    out = tmp_path / "serving"
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts/bench/serving.py"), "parts=[eval]", "workers=[1]",
         "episodes=1", "max_steps=3", "threads=1", "device=cpu", f"out={out}"],
        capture_output=True, text=True, timeout=600, cwd=ROOT,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    local, served = json.loads((out / "bench_serving_eval.json").read_text())
    assert (local["mode"], served["mode"]) == ("local", "server")
    assert served["same_outcomes"] and served["max_return_diff"] == 0.0  # one worker: exact
    assert local["episodes_per_s"] > 0 and served["episodes_per_s"] > 0
