"""Tiny demos and tiny checkpoints for the analysis tests, written by the tests themselves.

The checkpoints are built in process (random tiny policies saved as training checkpoints): the
analyses only need a loadable policy, and building one takes a second where training takes ten.
"""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from tensordict import NonTensorStack, TensorDict

from mopa_rl.data.synthetic import write_synthetic_file
from mopa_rl.models import MoPAPolicy, PolicyConfig, make_policy
from mopa_rl.train.checkpoint import save_checkpoint

ROOT = Path(__file__).resolve().parents[2]
DEMO_FRAMES = 31  # the episodes below: 12 + 9 + 10 steps


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two skills, 128 x 128 cameras like Fetch's (4 x 4 merged tokens per camera)."""
    d = tmp_path_factory.mktemp("analysis_demos")
    write_synthetic_file(d / "pick_apple.h5", [12, 9], seed=1, instruction="pick up the apple")
    write_synthetic_file(d / "place_bowl.h5", [10], seed=2, instruction="place the bowl")
    return d


@pytest.fixture(scope="session")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("analysis_cache")


def tiny_policy(variant: str = "mopa", queries_per_bank: int = 8, seed: int = 0) -> MoPAPolicy:
    """A random tiny policy on 128 px images, in eval mode."""
    torch.manual_seed(seed)
    cfg = PolicyConfig(variant=variant, queries_per_bank=queries_per_bank)
    return make_policy(cfg).eval()


@pytest.fixture(scope="session")
def policy_factory() -> Callable[..., MoPAPolicy]:
    return tiny_policy


#: Instructions of different lengths, so that P is right-padded in a batch.
INSTRUCTIONS = ("pick up the apple", "open the fridge door and hold it open", "place the bowl")


def frame_batch(n: int = 3, seed: int = 0) -> TensorDict:
    """``n`` random frames with the policy's inputs (128 px head and hand images, state, text)."""
    g = torch.Generator().manual_seed(seed)
    image = {
        cam: torch.randint(0, 256, (n, 3, 128, 128), dtype=torch.uint8, generator=g)
        for cam in ("fetch_head", "fetch_hand")
    }
    data = {
        "observation": {"image": image, "state": torch.randn(n, 42, generator=g)},
        "language_instruction": NonTensorStack(*[INSTRUCTIONS[i % 3] for i in range(n)]),
    }
    return TensorDict(data, batch_size=[n])


@pytest.fixture(scope="session")
def batch_factory() -> Callable[..., TensorDict]:
    return frame_batch


@pytest.fixture(scope="session")
def tiny_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A training-run directory (``checkpoints/last``) holding a tiny mopa policy."""
    run = tmp_path_factory.mktemp("analysis_run")
    save_checkpoint(run, 1, policy=tiny_policy(), trainer_state={}, meta={"test": True})
    return run


@pytest.fixture(scope="session")
def run_script() -> Callable[..., subprocess.CompletedProcess]:
    """``run_script("scripts/x.py", *overrides, check=True)``: the script as a user runs it."""

    def run(script: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        env = {**os.environ, "PYTHONUNBUFFERED": "1", "OMP_NUM_THREADS": "1"}
        proc = subprocess.run(
            [sys.executable, str(ROOT / script), *args],
            cwd=ROOT,
            capture_output=True,
            text=True,
            env=env,
            timeout=600,
        )
        if check and proc.returncode != 0:
            raise AssertionError(
                f"{script} failed ({proc.returncode}):\n{proc.stdout[-3000:]}\n{proc.stderr[-5000:]}"
            )
        return proc

    return run
