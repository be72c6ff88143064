"""The LeRobot dataset format, v3.0 (what ``lerobot`` 0.4.x writes and reads), as data.

A dataset is a folder::

    meta/info.json                                   codebase_version, fps, features, totals
    meta/stats.json                                  per-feature min/max/mean/std/count
    meta/tasks.parquet                               task string (pandas index) -> task_index
    meta/episodes/chunk-000/file-000.parquet         one row per episode: length, tasks, where
                                                     its frames and videos are
    data/chunk-000/file-000.parquet                  one row per frame (images as PNG bytes)
    videos/<feature>/chunk-000/file-000.mp4          video features (one file per episode here)

This module imports nothing beyond the standard library (the demo-buffer factory uses it to spot
a LeRobot folder); :mod:`mopa_rl.data.lerobot_arrow` holds the parquet side (``pyarrow``, the
``lerobot`` extra). Neither imports the ``lerobot`` package: it pins torch < 2.11, which this
project cannot use (docs/lerobot.md).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

__all__ = [
    "CODEBASE_VERSION",
    "DEFAULT_FEATURES",
    "IMAGE_PREFIX",
    "SEED_COLUMN",
    "SKILL_COLUMN",
    "SOURCE_COLUMN",
    "LeRobotFormatError",
    "chunk_path",
    "is_lerobot_dataset",
    "lerobot_root",
    "read_info",
]

CODEBASE_VERSION = "v3.0"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
DATA_DIR = "data"
_CHUNK = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = DATA_DIR + "/" + _CHUNK + ".parquet"
EPISODES_PATH = EPISODES_DIR + "/" + _CHUNK + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + _CHUNK + ".mp4"
#: Files per chunk folder (lerobot's ``DEFAULT_CHUNK_SIZE``).
CHUNK_SIZE = 1000
IMAGE_PREFIX = "observation.images."
#: Columns a mopa-rl export adds to ``meta/episodes`` (lerobot keeps extra columns): the skill,
#: the source ``file#traj`` and the reset seed (-1: unknown), so an import restores them.
SKILL_COLUMN, SOURCE_COLUMN, SEED_COLUMN = "mopa_rl/skill", "mopa_rl/source", "mopa_rl/seed"

#: The bookkeeping columns every frame has (lerobot's ``DEFAULT_FEATURES``), after the others.
DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}


class LeRobotFormatError(ValueError):
    """A LeRobot dataset does not have the expected layout; names the file and key."""

    def __init__(self, path: str | Path, problem: str, *, key: str | None = None) -> None:
        self.path, self.key, self.problem = str(path), key, problem
        where = f"{self.path}: {key}" if key else self.path
        super().__init__(f"{where}: {problem}")


def chunk_path(pattern: str, file_number: int, **fields: Any) -> str:
    """``pattern`` for the ``file_number``-th file (chunk folders of :data:`CHUNK_SIZE` files)."""
    chunk, file = divmod(file_number, CHUNK_SIZE)
    return pattern.format(chunk_index=chunk, file_index=file, **fields)


def chunk_file(chunk_index: int, file_index: int) -> int:
    """Inverse of :func:`chunk_path`'s numbering."""
    return chunk_index * CHUNK_SIZE + file_index


def is_lerobot_dataset(path: str | Path) -> bool:
    """Whether ``path`` is a folder holding ``meta/info.json``."""
    return (Path(path).expanduser() / INFO_PATH).is_file()


def lerobot_root(paths: str | Path | Sequence[str | Path]) -> Path | None:
    """The LeRobot dataset among demo ``paths``, or ``None`` when there is none.

    A LeRobot dataset must come alone: its rows and trajectory files' rows would need one layout.
    """
    items = [paths] if isinstance(paths, str | Path) else list(paths)
    found = [Path(p).expanduser() for p in items if is_lerobot_dataset(p)]
    if not found:
        return None
    if len(items) > 1:
        raise ValueError(
            f"demo paths {[str(p) for p in items]} mix the LeRobot dataset {found[0]} with other "
            "sources; pass a LeRobot dataset on its own"
        )
    return found[0]


def read_info(root: Path) -> dict[str, Any]:
    """``meta/info.json``, checked: a v3.x dataset with ``fps`` and ``features``."""
    path = root / INFO_PATH
    if not path.is_file():
        raise LeRobotFormatError(root, f"not a LeRobot dataset: no {INFO_PATH}")
    try:
        info = json.loads(path.read_text())
    except json.JSONDecodeError as err:
        raise LeRobotFormatError(path, f"invalid json ({err})") from None
    for key in ("codebase_version", "fps", "features"):
        if key not in info:
            raise LeRobotFormatError(path, "missing", key=key)
    version = str(info["codebase_version"])
    if not version.startswith("v3."):
        raise LeRobotFormatError(
            path,
            f"codebase_version {version!r}: only v3.x datasets are read (convert a v2.x one with "
            "lerobot's `lerobot.datasets.v30.convert_dataset_v21_to_v30`)",
            key="codebase_version",
        )
    return info
