"""Reading a LeRobot v3.0 dataset episode by episode, with ``pyarrow`` only.

One data file is read at a time (only the requested columns), then split into its episodes by the
``meta/episodes`` table; video features are decoded per episode from their mp4 spans. So memory
holds at most one data file's requested columns plus one episode's decoded frames.
"""

from __future__ import annotations

import io
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mopa_rl.data.lerobot_arrow import read_tasks
from mopa_rl.data.lerobot_format import (
    DATA_PATH,
    EPISODES_DIR,
    VIDEO_PATH,
    LeRobotFormatError,
    chunk_file,
    chunk_path,
    read_info,
)
from mopa_rl.data.lerobot_video import decode_frames

__all__ = ["LeRobotDatasetReader", "LeRobotEpisode"]


@dataclass
class LeRobotEpisode:
    """One episode's frames.

    Attributes:
        index: ``episode_index``.
        frames: feature -> ``(T, *shape)`` numpy array (shape-``[1]`` features as ``(T,)``;
            images and videos ``uint8 (T, H, W, 3)``).
        tasks: the task string of each frame, length ``T``.
        meta: the episode's row of ``meta/episodes`` (stats columns left out).
    """

    index: int
    frames: dict[str, np.ndarray]
    tasks: list[str]
    meta: dict[str, Any]

    @property
    def length(self) -> int:
        return len(self.tasks)


def _decode_png(cell: dict[str, Any] | None, root: Path, where: str) -> np.ndarray:
    from PIL import Image

    if cell is None:
        raise LeRobotFormatError(root, "missing image", key=where)
    if cell.get("bytes") is not None:
        image = Image.open(io.BytesIO(cell["bytes"]))
    elif cell.get("path"):
        image = Image.open(root / cell["path"])
    else:
        raise LeRobotFormatError(root, "image cell has neither bytes nor path", key=where)
    return np.asarray(image.convert("RGB"))


def _numeric(column: pa.ChunkedArray, dtype: str, t: int) -> np.ndarray:
    """A numeric column as ``(T,)`` or ``(T, D)``, without going through Python objects."""
    array = column.combine_chunks()
    if pa.types.is_fixed_size_list(array.type) or pa.types.is_list(array.type):
        return array.flatten().to_numpy(zero_copy_only=False).astype(dtype).reshape(t, -1)
    return array.to_numpy(zero_copy_only=False).astype(dtype)


class LeRobotDatasetReader:
    """A LeRobot v3.0 dataset folder (``meta/``, ``data/``, ``videos/``).

    Attributes:
        root: the folder; info: ``meta/info.json``; features: its ``features``; fps: its ``fps``.
        tasks: ``task_index -> task``; episodes: ``meta/episodes`` rows by ``episode_index``.
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root).expanduser().absolute()
        self.info = read_info(self.root)
        self.features: dict[str, dict[str, Any]] = self.info["features"]
        self.fps = float(self.info["fps"])
        self.tasks = read_tasks(self.root)
        self.episodes = self._read_episodes()
        total = self.info.get("total_frames")
        counted = sum(int(e["length"]) for e in self.episodes)
        if total is not None and int(total) != counted:
            raise LeRobotFormatError(
                self.root / "meta/info.json",
                f"total_frames {total}, but meta/episodes lengths sum to {counted}",
                key="total_frames",
            )

    def _read_episodes(self) -> list[dict[str, Any]]:
        files = sorted((self.root / EPISODES_DIR).glob("*/*.parquet"))
        if not files:
            raise LeRobotFormatError(self.root, f"no {EPISODES_DIR}/chunk-*/file-*.parquet")
        rows: list[dict[str, Any]] = []
        for path in files:
            names = pq.read_schema(path).names
            cols = [c for c in names if not c.startswith("stats/")]
            for need in ("episode_index", "length", "data/chunk_index", "data/file_index"):
                if need not in names:
                    raise LeRobotFormatError(path, "missing column", key=need)
            rows.extend(pq.read_table(path, columns=cols).to_pylist())
        rows.sort(key=lambda r: int(r["episode_index"]))
        if [int(r["episode_index"]) for r in rows] != list(range(len(rows))):
            raise LeRobotFormatError(self.root / EPISODES_DIR, "episode_index is not 0..E-1")
        return rows

    @property
    def num_frames(self) -> int:
        return sum(int(e["length"]) for e in self.episodes)

    def video_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if f["dtype"] == "video"]

    def _data_file(self, number: int) -> Path:
        pattern = self.info.get("data_path") or DATA_PATH
        return self.root / chunk_path(pattern, number)

    def _video(self, ep: dict[str, Any], key: str, t: int) -> np.ndarray:
        number = chunk_file(ep[f"videos/{key}/chunk_index"], ep[f"videos/{key}/file_index"])
        pattern = self.info.get("video_path") or VIDEO_PATH
        path = self.root / chunk_path(pattern, number, video_key=key)
        if not path.is_file():
            raise LeRobotFormatError(path, f"missing video of episode {ep['episode_index']}")
        shape = self.features[key]["shape"]
        hw = (shape[0], shape[1]) if shape[-1] == 3 else (shape[1], shape[2])
        start = float(ep[f"videos/{key}/from_timestamp"])
        return decode_frames(path, start, t, self.fps, hw)

    def _episode(
        self, ep: dict[str, Any], table: pa.Table, keys: Sequence[str], path: Path
    ) -> LeRobotEpisode:
        t = int(ep["length"])
        index = int(ep["episode_index"])
        order = np.argsort(table["frame_index"].to_numpy(), kind="stable")
        if not np.array_equal(table["frame_index"].to_numpy()[order], np.arange(t)):
            raise LeRobotFormatError(
                path, f"episode {index}: frame_index is not 0..{t - 1}", key="frame_index"
            )
        table = table.take(pa.array(order))
        frames: dict[str, np.ndarray] = {}
        for key in keys:
            dtype = self.features[key]["dtype"]
            if dtype == "video":
                frames[key] = self._video(ep, key, t)
            elif dtype == "image":
                cells = table[key].to_pylist()
                frames[key] = np.stack([_decode_png(c, self.root, key) for c in cells])
            else:
                frames[key] = _numeric(table[key], dtype, t)
        missing = sorted(set(table["task_index"].to_pylist()) - set(self.tasks))
        if missing:
            raise LeRobotFormatError(path, f"task_index {missing} not in meta/tasks.parquet")
        tasks = [self.tasks[i] for i in table["task_index"].to_pylist()]
        return LeRobotEpisode(index, frames, tasks, ep)

    def iter_episodes(self, keys: Sequence[str]) -> Iterator[LeRobotEpisode]:
        """Every episode in ``episode_index`` order, with the features ``keys``."""
        unknown = [k for k in keys if k not in self.features]
        if unknown:
            raise LeRobotFormatError(
                self.root / "meta/info.json", f"no features {unknown}; has {sorted(self.features)}"
            )
        stored = [k for k in keys if self.features[k]["dtype"] != "video"]
        columns = list(dict.fromkeys([*stored, "episode_index", "frame_index", "task_index"]))
        by_file: dict[int, list[dict[str, Any]]] = {}
        for ep in self.episodes:
            by_file.setdefault(
                chunk_file(ep["data/chunk_index"], ep["data/file_index"]), []
            ).append(ep)
        for number in sorted(by_file):
            path = self._data_file(number)
            if not path.is_file():
                raise LeRobotFormatError(path, "missing data file")
            have = pq.read_schema(path).names
            absent = [c for c in columns if c not in have]
            if absent:
                raise LeRobotFormatError(path, f"missing columns {absent}")
            table = pq.read_table(path, columns=columns)
            episode_of_row = table["episode_index"].to_numpy()
            for ep in by_file[number]:
                rows = np.flatnonzero(episode_of_row == int(ep["episode_index"]))
                if len(rows) != int(ep["length"]):
                    raise LeRobotFormatError(
                        path,
                        f"episode {ep['episode_index']} has {len(rows)} frames, meta/episodes "
                        f"says {ep['length']}",
                        key="episode_index",
                    )
                yield self._episode(ep, table.take(pa.array(rows)), keys, path)
