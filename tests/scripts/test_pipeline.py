"""The main job through the scripts' own entry points: demos -> train -> checkpoint -> resume -> evaluate."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SKILL = "MiniHAB-PickApple-v0"

pytestmark = [pytest.mark.sim, pytest.mark.render, pytest.mark.slow]


def _run(*args: str) -> subprocess.CompletedProcess:
    proc = subprocess.run(
        [sys.executable, *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=900,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    assert proc.returncode == 0, f"{args[0]} failed:\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
    return proc


def test_demos_train_resume_evaluate(tmp_path: Path) -> None:
    demos, run, evals = tmp_path / "demos", tmp_path / "run", tmp_path / "eval"
    _run(
        "scripts/make_demos.py",
        f"skill={SKILL}",
        "episodes_per_skill=2",
        "seed=0",
        f"out={demos}",
        "progress=false",
    )
    summary = json.loads((demos / "summary.json").read_text())
    assert summary[SKILL]["successful"] == 2 and summary[SKILL]["seeds"] == [0, 1]

    train = [
        "scripts/train.py",
        "experiment=quickstart",
        f"suite={SKILL}",
        f"data.dir={demos}",
        f"data.cache_dir={tmp_path / 'cache'}",
        f"out={run}",
        "data.batch_size=8",
        "train.checkpoint_every=2",
        "train.progress=false",
    ]
    _run(
        *train, "train.steps=4", "eval.every=4", "eval.episodes=1", "eval.max_steps=5"
    )  # + in-training eval
    periodic = json.loads((run / "eval" / "step_00000004" / "results.json").read_text())
    assert list(periodic["skills"]) == [SKILL] and periodic["protocol"]["max_steps"] == 5
    assert list((run / "logs").rglob("success_mean.csv")), (
        "the in-training evaluation was not logged"
    )
    _run(*train, "train.steps=6", "resume=true")  # continue the same run to 6 steps
    meta = json.loads((run / "checkpoints" / "last" / "meta.json").read_text())
    assert meta["step"] == 6

    out = _run(
        "scripts/evaluate.py",
        f"checkpoint={run}",
        f"suite={SKILL}",
        "runs=2",
        "episodes=1",
        "workers=1",
        "max_steps=12",
        "videos=1",
        f"out={evals}",
    )
    results = json.loads((evals / "results.json").read_text())
    assert set(results["skills"]) == {SKILL} and results["skills"][SKILL]["runs"] == [
        0.0,
        0.0,
    ]  # 12 steps cannot finish
    assert 0.0 <= results["mean"] <= 100.0 and results["protocol"]["runs"] == 2
    episodes = [json.loads(line) for line in (evals / "episodes.jsonl").read_text().splitlines()]
    assert [e["seed"] for e in episodes] == [
        1_000_000_000,
        1_000_100_000,
    ]  # held-out seeds, one block per run
    assert all(e["steps"] == 12 for e in episodes)
    assert len(list((evals / "videos").glob("*.mp4"))) == 1
    assert "| Method | PickApple | Mean |" in out.stdout

    demonstrator = _run(
        "scripts/evaluate.py",
        "policy=demonstrator",
        f"suite={SKILL}",
        "runs=1",
        "episodes=1",
        "workers=1",
        f"out={tmp_path / 'demonstrator'}",
    )
    assert json.loads((tmp_path / "demonstrator" / "results.json").read_text())["mean"] == 100.0, (
        demonstrator.stdout
    )

    # The diagnostic hybrid with every dim from the demonstrator is the demonstrator, step for step.
    hybrid = [
        "scripts/evaluate.py",
        f"checkpoint={run}",
        f"suite={SKILL}",
        "runs=1",
        "episodes=1",
        "workers=1",
        "demonstrator_dims=[0,1,2,3,4,5,6,7,8,9,10]",
        f"out={tmp_path / 'hybrid'}",
    ]
    out = _run(*hybrid)
    assert "+ demonstrator dims [0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 10]" in out.stdout
    (ours,) = _episodes(tmp_path / "hybrid")
    (theirs,) = _episodes(tmp_path / "demonstrator")
    assert (ours["success"], ours["steps"]) == (theirs["success"], theirs["steps"])
    assert abs(ours["ret"] - theirs["ret"]) < 1e-6
    for bad, message in (
        ("demonstrator_prob=1.5", "demonstrator_prob must be in [0, 1]"),
        ("demonstrator_dims=[3,11]", "demonstrator_dims=[3, 11]: need distinct indices in 0..10"),
    ):
        proc = subprocess.run(
            [sys.executable, *hybrid[:-2], bad, f"out={tmp_path / 'bad'}"],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-2000:]


def _episodes(out: Path) -> list[dict]:
    return [json.loads(line) for line in (out / "episodes.jsonl").read_text().splitlines()]
