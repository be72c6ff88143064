"""``make quickstart``'s script at tiny settings: the chart holds the trained policy beside the
demonstrators on the same seeds, and the loss curve is written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

pytestmark = [pytest.mark.sim, pytest.mark.render, pytest.mark.slow]


def _quickstart(out: Path) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [
            sys.executable,
            "scripts/quickstart.py",
            "suite=MiniHAB-Drawer",
            "demos_per_skill=1",
            "train_steps=4",
            "eval_episodes=1",
            "max_steps=8",
            "videos=0",
            "workers=1",
            f"out={out}",
        ],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.returncode == 0, f"{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


def test_quickstart_reports_policy_beside_demonstrators(tmp_path: Path) -> None:
    out = tmp_path / "qs"
    proc = _quickstart(out)
    skills = ["MiniHAB-OpenDrawer-v0", "MiniHAB-CloseDrawer-v0"]
    summary = json.loads((out / "demos" / "summary.json").read_text())
    assert sorted(summary) == sorted(skills)
    results = json.loads((out / "eval" / "results.json").read_text())
    assert list(results["skills"]) == skills
    # Both rows, evaluated on the same held-out seeds.
    table = (out / "eval" / "results.md").read_text()
    rows = [line for line in table.splitlines() if line.startswith("| ")]
    assert any(r.startswith("| MoPA (run)") for r in rows), table
    assert any(r.startswith("| demonstrator") for r in rows), table
    ours = [json.loads(x) for x in (out / "eval" / "episodes.jsonl").read_text().splitlines()]
    theirs = [
        json.loads(x)
        for x in (out / "eval" / "demonstrator" / "episodes.jsonl").read_text().splitlines()
    ]
    assert [(e["skill"], e["seed"]) for e in ours] == [(e["skill"], e["seed"]) for e in theirs]
    assert all(e["steps"] == 8 for e in ours + theirs)  # 8 steps finish no skill
    assert (out / "run" / "loss.png").stat().st_size > 0
    assert (out / "eval" / "success.png").stat().st_size > 0
    assert "training-loss curve" in proc.stdout and "| demonstrator |" in proc.stdout

    # A second call keeps the finished training run and redoes only the evaluation.
    again = _quickstart(out)
    assert "already holds the finished 4-step run" in again.stdout
