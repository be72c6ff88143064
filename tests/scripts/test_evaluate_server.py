"""``scripts/evaluate.py inference=server``: one served policy copy gives the per-worker results,
and the protocol in results.json says how it was served; a bad ``inference=`` fails at once."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mopa_rl.eval.runner import EpisodeSpec, run_episodes
from mopa_rl.models import MLPConfig, PolicyConfig, load_policy, make_policy
from mopa_rl.splits import eval_seeds

ROOT = Path(__file__).resolve().parents[2]
SKILL = "MiniHAB-OpenDrawer-v0"


def _evaluate(*overrides: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "scripts/evaluate.py", *overrides],
        capture_output=True, text=True, cwd=ROOT, timeout=600,
    )  # fmt: skip


def test_a_bad_inference_value_is_refused_before_any_episode(tmp_path: Path) -> None:
    proc = _evaluate("policy=demonstrator", "inference=gpu", f"out={tmp_path}")
    assert proc.returncode != 0
    assert "inference must be 'local' or 'server', got 'gpu'" in proc.stderr


@pytest.mark.sim
@pytest.mark.slow  # a subprocess that imports the simulator and the runner: ~30 s
def test_inference_server_gives_the_in_process_episodes(tmp_path: Path) -> None:
    torch.manual_seed(0)
    cfg = PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=32, depth=2))
    make_policy(cfg).save(tmp_path / "ckpt")
    out = tmp_path / "eval"
    proc = _evaluate(
        f"checkpoint={tmp_path / 'ckpt'}", f"suite={SKILL}", "runs=1", "episodes=2",
        "max_steps=6", "workers=1", "inference=server", "inference_device=cpu", f"out={out}",
    )  # fmt: skip
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    protocol = json.loads((out / "results.json").read_text())["protocol"]
    assert protocol["inference_server"]["device"] == "cpu"
    # how the policy acted is part of the protocol: the checkpoint's own 2 of 4, sampled, EMA
    assert {k: protocol["policy"][k] for k in ("kind", "ema", "n_exec", "noise_scale")} == {
        "kind": "checkpoint", "ema": True, "n_exec": 2, "noise_scale": 1.0,
    }  # fmt: skip
    rows = [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
    plan = [EpisodeSpec(SKILL, 0, s) for s in eval_seeds(0, 2)]
    expected = run_episodes(plan, load_policy(tmp_path / "ckpt").eval(), max_steps=6)
    assert [(r["seed"], r["steps"], r["ret"]) for r in rows] == [
        (e.seed, e.steps, e.ret) for e in expected
    ]
