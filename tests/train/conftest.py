"""Small MS-HAB-format demo files for the training tests (synthetic, written by the test)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mopa_rl.data.synthetic import write_synthetic_file

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("demos")
    write_synthetic_file(d / "pick_apple.h5", [30, 22, 17], seed=1, instruction="pick up the apple")
    write_synthetic_file(
        d / "place_bowl.h5", [25, 19], seed=2, instruction="place the bowl on the table"
    )
    return d


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("demo_cache")


def train_cmd(demo_dir: Path, cache_dir: Path, out: Path, *overrides: str) -> list[str]:
    """``scripts/train.py`` with the tiny quickstart preset and small batches."""
    return [
        sys.executable,
        str(ROOT / "scripts" / "train.py"),
        "experiment=quickstart",
        f"data.dir={demo_dir}",
        f"data.cache_dir={cache_dir}",
        f"out={out}",
        "data.batch_size=8",
        "train.progress=false",
        "train.threads=1",
        *overrides,
    ]


def run_train(
    demo_dir: Path, cache_dir: Path, out: Path, *overrides: str, check: bool = True
) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.run(
        train_cmd(demo_dir, cache_dir, out, *overrides),
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    if check and proc.returncode != 0:
        raise AssertionError(
            f"train.py failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-6000:]}"
        )
    return proc
