"""Smoke run of scripts/bench/policy.py with tiny settings (subprocess, as users run it)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_bench_policy_smoke(tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    cmd = [
        sys.executable,
        str(ROOT / "scripts" / "bench" / "policy.py"),
        "--batch", "2",
        "--repeats", "1",
        "--override", "model.image_size=[64,64]",
        "--json", str(out),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "overhead" in proc.stdout
    result = json.loads(out.read_text())
    params = result["parameters"]
    assert params["total"] == sum(v for k, v in params.items() if k != "total")
    for key in ("train_step_s", "train_backbone_forward_s", "chunk_s", "chunk_decoder_eval_s"):
        assert result[key] > 0


def test_bench_policy_2b_random_params_only(tmp_path: Path) -> None:
    """The GPU benchmark's 2B code path builds (on the meta device: nothing allocated)."""
    out = tmp_path / "bench.json"
    cmd = [
        sys.executable,
        str(ROOT / "scripts" / "bench" / "policy.py"),
        "--model", "qwen3vl_2b_random",
        "--params-only",
        "--json", str(out),
    ]  # fmt: skip
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr[-2000:]
    params = json.loads(out.read_text())["parameters"]
    backbone = params["backbone.vision"] + params["backbone.text (incl. embeddings)"]
    assert 2.0e9 < backbone < 2.25e9
    assert json.loads(out.read_text())["dtype"] == "bfloat16"
