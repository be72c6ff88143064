"""``scripts/evaluate.py checkpoints={group: run, ...}``: a bad routing fails before any episode
runs, with a message naming the key or value and what was expected."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mopa_rl.models import MLPConfig, PolicyConfig, make_policy

ROOT = Path(__file__).resolve().parents[2]


def _evaluate(*overrides: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "scripts/evaluate.py", *overrides],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )  # fmt: skip


@pytest.mark.slow  # four subprocesses that import the evaluation stack: ~40 s
def test_bad_routes_are_refused_before_any_episode(tmp_path: Path) -> None:
    torch.manual_seed(0)
    make_policy(PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=8, depth=1))).save(
        tmp_path / "ckpt"
    )
    ckpt, out = tmp_path / "ckpt", f"out={tmp_path / 'eval'}"
    cases = {
        f"checkpoints={{MiniHAB-Pikc:{ckpt}}}": "route key 'MiniHAB-Pikc' is neither a MiniHAB suite nor a skill",
        f"checkpoints={{MiniHAB-Pick:{ckpt}}}": "no route covers ['MiniHAB-PlaceApple-v0'",
        "checkpoints=[a,b]": "checkpoints= must map suite or skill names to run directories",
    }
    for override, message in cases.items():
        proc = _evaluate(override, "suite=MiniHAB-SetTable", out)
        assert proc.returncode != 0 and message in proc.stderr, (override, proc.stderr[-1500:])
    proc = _evaluate(f"checkpoint={ckpt}", f"checkpoints={{MiniHAB-Pick:{ckpt}}}", out)
    assert "give checkpoint=RUN or checkpoints={suite or skill: RUN, ...}, not both" in proc.stderr
    assert not (tmp_path / "eval" / "results.json").exists()
