"""Smoke tests of scripts/lerobot_export.py and scripts/lerobot_import.py through subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mopa_rl.data.lerobot_export import export_lerobot
from mopa_rl.data.lerobot_reader import LeRobotDatasetReader
from mopa_rl.data.synthetic import write_synthetic_file

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, *overrides: str) -> str:
    env = {**os.environ, "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *overrides],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    return proc.stdout


@pytest.mark.slow  # four script starts: about 30 s on two cores
def test_export_then_import_scripts(tmp_path: Path) -> None:
    demos = tmp_path / "demos"
    write_synthetic_file(demos / "pick.h5", [3, 4], image_hw=(16, 16), instruction="pick it up")
    out = tmp_path / "lr"
    cache = tmp_path / "cache"
    printed = _run(
        "lerobot_export.py", f"src={demos}", f"out={out}", f"cache_dir={cache}", "progress=false"
    )
    assert "2 episodes, 7 frames, 1 tasks" in printed
    assert LeRobotDatasetReader(out).tasks == {0: "pick it up"}
    printed = _run("lerobot_import.py", f"src={out}", f"cache_dir={cache}", "progress=false")
    assert "2 episodes, 7 frames, cameras ['fetch_head', 'fetch_hand'] (16, 16)" in printed
    assert "state 42, action 11 (fetch), 1 instructions; converted" in printed
    again = _run("lerobot_import.py", f"src={out}", f"cache_dir={cache}", "progress=false")
    assert "; cached at" in again


def test_import_script_names_a_missing_camera(tmp_path: Path) -> None:
    demos = tmp_path / "demos"
    write_synthetic_file(demos / "pick.h5", [3], image_hw=(16, 16))
    out = export_lerobot(demos, tmp_path / "lr", cache_dir=tmp_path / "c")
    proc = subprocess.run(
        [
            sys.executable,
            str(ROOT / "scripts/lerobot_import.py"),
            f"src={out}",
            f"cache_dir={tmp_path / 'c'}",
            "+camera_map.fetch_head=top",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
    )
    assert proc.returncode != 0
    assert "no feature 'observation.images.top'" in proc.stderr


@pytest.mark.parametrize("bad", ["images=gif"])
def test_export_script_refuses_bad_settings(tmp_path: Path, bad: str) -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts/lerobot_export.py"), "src=x", f"out={tmp_path}", bad],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert proc.returncode != 0 and "expected image or video" in proc.stderr


@pytest.mark.slow  # a training run: about 30 s on two cores
def test_train_reads_a_lerobot_dataset_through_data_dir(tmp_path: Path) -> None:
    demos = tmp_path / "demos"
    write_synthetic_file(demos / "pick.h5", [6, 5], image_hw=(16, 16), instruction="pick it up")
    out = export_lerobot(demos, tmp_path / "lr", cache_dir=tmp_path / "c")
    printed = _run(
        "train.py",
        "experiment=state_mlp",
        f"data.dir={out}",
        f"data.cache_dir={tmp_path / 'cache'}",
        "data.batch_size=4",
        "data.prefetch=0",
        "train.steps=2",
        "train.progress=false",
        f"out={tmp_path / 'run'}",
    )
    assert "[train] 2 steps" in printed
    assert (tmp_path / "run" / "checkpoints" / "last").exists()
