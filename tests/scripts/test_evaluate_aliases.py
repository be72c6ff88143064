"""scripts/evaluate.py's deprecated spellings from when the demonstrators were called experts:
``with_expert=``, ``expert_dims=``, ``expert_prob=`` and ``policy=expert`` still work, with a
warning naming the new key (no simulation is started here)."""

from __future__ import annotations

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _evaluate_module():
    spec = importlib.util.spec_from_file_location("_evaluate_script", ROOT / "scripts/evaluate.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses resolve the config's annotations through it
    spec.loader.exec_module(module)
    return module


def test_old_keys_move_to_the_demonstrator_keys_with_a_warning() -> None:
    ev = _evaluate_module()
    cfg = ev.EvaluateConfig(
        out="x", policy="expert", with_expert=True, expert_dims=[7], expert_prob=0.5
    )
    with pytest.warns(DeprecationWarning) as record:
        ev.resolve_deprecated(cfg)
    messages = " ".join(str(w.message) for w in record)
    for new in (
        "with_demonstrator=",
        "demonstrator_dims=",
        "demonstrator_prob=",
        "policy=demonstrator",
    ):
        assert f"use {new}" in messages
    assert (cfg.policy, cfg.with_demonstrator, cfg.demonstrator_dims, cfg.demonstrator_prob) == (
        "demonstrator",
        True,
        [7],
        0.5,
    )
    assert (cfg.with_expert, cfg.expert_dims, cfg.expert_prob) == (None, None, None)
    both = ev.EvaluateConfig(out="x", expert_prob=0.5, demonstrator_prob=0.25)
    with pytest.raises(ValueError, match="keep demonstrator_prob= only"):
        ev.resolve_deprecated(both)


def test_the_command_line_accepts_the_old_keys_and_says_so(tmp_path: Path) -> None:
    # policy=expert expert_prob=0.5 is policy=demonstrator demonstrator_prob=0.5: refused (a
    # hybrid needs a checkpoint) before any episode runs, after the warnings.
    proc = subprocess.run(
        [
            sys.executable,
            "scripts/evaluate.py",
            "policy=expert",
            "expert_prob=0.5",
            f"out={tmp_path}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.returncode != 0, proc.stdout[-2000:]
    assert "expert_prob= is deprecated, use demonstrator_prob=" in proc.stderr, proc.stderr[-3000:]
    assert "policy=expert is deprecated, use policy=demonstrator" in proc.stderr
    assert "demonstrator_dims / demonstrator_prob make a checkpoint a hybrid" in proc.stderr
