"""Fixtures: small MS-HAB-format files written by the tests themselves, with their raw arrays."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from mopa_rl.data.mshab_writer import MSHABTrajectoryWriter
from mopa_rl.data.synthetic import SYNTHETIC_ENV_INFO, synthetic_episode

IMAGE_HW = (16, 16)


def write_file(
    path: Path, lengths: list[int], *, seed: int = 0, **kwargs: Any
) -> list[dict[str, Any]]:
    """Write an MS-HAB file with one synthetic episode per length; returns the raw episodes."""
    rng = np.random.default_rng(seed)
    episodes = []
    with MSHABTrajectoryWriter(path, SYNTHETIC_ENV_INFO, overwrite=True, commit_every=2) as writer:
        for i, length in enumerate(lengths):
            ep = synthetic_episode(rng, length, image_hw=IMAGE_HW, **kwargs)
            writer.add_episode(**ep, episode_seed=seed * 1000 + i)
            episodes.append(ep)
    return episodes


@pytest.fixture
def make_file() -> Callable[..., list[dict[str, Any]]]:
    """``make_file(path, lengths, seed=0, **synthetic_episode_kwargs)`` -> the raw episodes."""
    return write_file


@pytest.fixture
def suite(tmp_path: Path) -> dict[str, Any]:
    """Two skill files under ``src/``: pick apple (3 episodes) and place bowl (2 episodes)."""
    root = tmp_path / "src"
    pick = write_file(root / "pick" / "013_apple.h5", [5, 7, 3], seed=1)
    place = write_file(root / "place" / "024_bowl.h5", [4, 6], seed=2)
    return {
        "root": root,
        "files": [root / "pick" / "013_apple.h5", root / "place" / "024_bowl.h5"],
        "episodes": pick + place,
        "skills": ["pick/013_apple"] * 3 + ["place/024_bowl"] * 2,
        "instructions": ["pick up the apple"] * 3 + ["place the bowl"] * 2,
        "cache": tmp_path / "cache",
    }
