"""scripts/rl.py's run on MiniHAB: iterations, evaluation, the best iteration, resuming."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file

from mopa_rl.models import make_policy
from mopa_rl.models.config import MLPConfig, PolicyConfig
from mopa_rl.rl.config import RLConfig
from mopa_rl.rl.run import RLRun, run_rl

ROOT = Path(__file__).resolve().parents[2]
SKILL = "MiniHAB-OpenDrawer-v0"


@pytest.fixture(scope="module")
def start(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A small state-only flow policy folder (RL starts from any policy folder)."""
    torch.manual_seed(0)
    folder = tmp_path_factory.mktemp("start") / "policy"
    make_policy(PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=16, depth=1))).save(
        folder
    )
    return folder


def _cfg(start: Path, out: Path, iterations: int, **kw) -> RLConfig:
    base = dict(
        checkpoint=str(start),
        out=str(out),
        suite=SKILL,
        iterations=iterations,
        decisions_per_iteration=16,
        minibatch_size=8,
        epochs=2,
        critic_warmup=1,
        eval_every=2,
        eval_episodes=1,
        max_steps=10,
        collector="single",
        progress=False,
    )
    return RLConfig(**{**base, **kw})


@pytest.mark.sim
@pytest.mark.slow
def test_rl_run_trains_evaluates_keeps_the_best_and_resumes(start: Path, tmp_path: Path) -> None:
    out = tmp_path / "rl"
    summary = run_rl(_cfg(start, out, 2))
    assert [r["iteration"] for r in summary["iterations"]] == [0, 2]  # evaluated: start, every 2
    state = json.loads((out / "state.json").read_text())
    rows = state["iterations"]
    assert [r["iteration"] for r in rows] == [0, 1, 2] and state["finished"] == 2
    assert rows[1]["critic_only"] and not rows[2]["critic_only"]
    assert rows[2]["decisions"] == 16 and rows[2]["env_steps"] == 64  # 2 iterations x 16 x 2
    assert rows[1]["losses"]["max_ratio"] == pytest.approx(1.0, abs=1e-4)  # critic only
    for k in (0, 2):
        results = json.loads((out / f"iter_{k}" / "results.json").read_text())
        assert list(results["skills"]) == [SKILL] and results["protocol"]["split"] == "val"
    # The critic warm-up leaves the policy; the PPO iteration changes it.
    w0 = load_file(out / "iter_0" / "policy" / "model.safetensors")
    w2 = load_file(out / "iter_2" / "policy" / "model.safetensors")
    assert any(not torch.equal(w0[k], w2[k]) for k in w0 if k.startswith("field."))
    assert (out / "best").resolve().is_dir() and (out / "curve.png").is_file()
    assert [p.name for p in out.glob("rl_state_*.pt")] == ["rl_state_0002.pt"]
    assert set(summary["seconds"]) == {"collect", "update", "eval"}
    logged = (out / "logs" / "rl" / "scalars" / "eval" / "success_mean.csv").read_text().split()
    assert [line.split(",")[0] for line in logged] == ["0", "64"]  # at their env steps

    # Again with more iterations: continues after iteration 2 with the saved optimizer state.
    summary = run_rl(_cfg(start, out, 3))
    rows = json.loads((out / "state.json").read_text())["iterations"]
    assert [r["iteration"] for r in rows] == [0, 1, 2, 3]
    assert rows[3]["env_steps"] == 96 and summary["iterations"][-1]["iteration"] == 3

    with pytest.raises(ValueError, match="continues an RL run from"):
        RLRun(_cfg(start, out, 4, checkpoint=str(tmp_path / "other")))


@pytest.mark.parametrize(
    ("override", "match"),
    [
        ({"reward": "staged"}, "reward must be one of"),
        ({"noise": "ou"}, "noise must be one of"),
        ({"iterations": 0}, "iterations must be >= 1"),
        ({"gamma": 1.5}, "0 < gamma <= 1"),
    ],
)
def test_bad_settings_are_named_before_anything_runs(
    start: Path, tmp_path: Path, override: dict, match: str
) -> None:
    with pytest.raises(ValueError, match=match):
        RLRun(replace(_cfg(start, tmp_path / "rl", 1), **override))
    assert not (tmp_path / "rl").exists()


@pytest.mark.sim
@pytest.mark.slow
def test_rl_script_runs_from_the_command_line(start: Path, tmp_path: Path) -> None:
    out = tmp_path / "cli"
    cmd = [
        sys.executable,
        "scripts/rl.py",
        f"checkpoint={start}",
        f"out={out}",
        f"suite={SKILL}",
        "iterations=1",
        "decisions_per_iteration=8",
        "minibatch_size=8",
        "eval_every=1",
        "eval_episodes=1",
        "max_steps=6",
        "collector=single",
        "progress=false",
    ]
    proc = subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env={**os.environ}
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "[rl] best: iteration" in proc.stdout
    assert json.loads((out / "summary.json").read_text())["env_steps"] == 16
