"""Writing a LeRobot v3.0 dataset, one episode at a time, atomically.

Everything is written under ``.<name>.tmp-<random>`` next to the target and renamed to it by
:meth:`LeRobotDatasetWriter.close`: a failed or killed export leaves no folder that looks like a
dataset (a leftover ``.tmp-`` folder is never read; the next export with the same target removes
it). Frames go to ``data/`` parquet files of at most ``data_file_mb`` (split at episode
boundaries), video features to one mp4 per episode and camera.
"""

from __future__ import annotations

import io
import json
import os
import shutil
import uuid
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from mopa_rl.data.lerobot_arrow import arrow_schema, tasks_table
from mopa_rl.data.lerobot_format import (
    CODEBASE_VERSION,
    DATA_PATH,
    DEFAULT_FEATURES,
    EPISODES_PATH,
    INFO_PATH,
    STATS_PATH,
    TASKS_PATH,
    VIDEO_PATH,
    chunk_path,
)
from mopa_rl.data.lerobot_video import encode_frames, video_info

__all__ = ["LeRobotDatasetWriter"]


def _png(frame: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    # compress_level 1: several times faster than PNG's default and still lossless.
    Image.fromarray(frame).save(buf, format="PNG", compress_level=1)
    return buf.getvalue()


class _Stats:
    """min / max / mean / std / count of one feature, streamed (float64 sums)."""

    def __init__(self, image: bool) -> None:
        self.image = image
        self.n = 0
        self.frames = 0
        self.lo = self.hi = self.s1 = self.s2 = None

    def update(self, x: np.ndarray) -> None:
        self.frames += len(x)
        if self.image:  # per channel over all pixels, scaled to [0, 1] as lerobot does
            x = x.reshape(-1, x.shape[-1]).astype(np.float64) / 255.0
        else:
            x = x.reshape(len(x), -1).astype(np.float64)
        lo, hi = x.min(0), x.max(0)
        self.lo = lo if self.lo is None else np.minimum(self.lo, lo)
        self.hi = hi if self.hi is None else np.maximum(self.hi, hi)
        self.s1 = x.sum(0) + (0 if self.s1 is None else self.s1)
        self.s2 = (x * x).sum(0) + (0 if self.s2 is None else self.s2)
        self.n += len(x)

    def result(self) -> dict[str, list]:
        mean = self.s1 / self.n
        std = np.sqrt(np.maximum(self.s2 / self.n - mean * mean, 0.0))
        shape = (-1, 1, 1) if self.image else (-1,)  # lerobot keeps image stats as (C, 1, 1)
        out = {k: v.reshape(shape).tolist() for k, v in (("min", self.lo), ("max", self.hi))}
        out |= {"mean": mean.reshape(shape).tolist(), "std": std.reshape(shape).tolist()}
        return out | {"count": [self.frames]}


class LeRobotDatasetWriter:
    """Build a LeRobot v3.0 dataset at ``root`` (see the module docstring).

    Args:
        root: the dataset folder to create; it must not exist unless ``overwrite``.
        features: lerobot feature specs (``{"dtype", "shape", "names"}``) of the per-frame
            values; ``DEFAULT_FEATURES`` (index, timestamps, task index) are added.
            ``"image"``/``"video"`` features have shape ``[H, W, 3]``.
        fps: frames per second (timestamps are ``frame_index / fps``).
        robot_type: recorded in ``info.json``.
        lossless_video: encode video features losslessly (:mod:`mopa_rl.data.lerobot_video`).
        data_file_mb: start a new data file once the current one holds about this much.
    """

    def __init__(
        self,
        root: str | Path,
        features: Mapping[str, Mapping[str, Any]],
        *,
        fps: int,
        robot_type: str | None = None,
        lossless_video: bool = True,
        data_file_mb: float = 100.0,
        overwrite: bool = False,
    ) -> None:
        self.root = Path(root).expanduser().absolute()
        if self.root.exists() and not overwrite:
            raise FileExistsError(f"{self.root} exists (pass overwrite=True to replace it)")
        clash = sorted(set(features) & set(DEFAULT_FEATURES))
        if clash:
            raise ValueError(f"features {clash} are written by the writer itself")
        self.features = {k: {**dict(f), "shape": list(f["shape"])} for k, f in features.items()}
        self.features |= json.loads(json.dumps(DEFAULT_FEATURES))
        self.fps, self.robot_type, self.lossless = int(fps), robot_type, lossless_video
        self.overwrite, self.data_file_bytes = overwrite, data_file_mb * 2**20
        self.schema = arrow_schema(self.features)
        self.video_keys = [k for k, f in self.features.items() if f["dtype"] == "video"]
        self.tmp = self.root.parent / f".{self.root.name}.tmp-{uuid.uuid4().hex[:8]}"
        for stale in self.root.parent.glob(f".{self.root.name}.tmp-*"):
            shutil.rmtree(stale, ignore_errors=True)
        self.tmp.mkdir(parents=True)
        self.tasks: list[str] = []
        self.episodes: list[dict[str, Any]] = []
        self.frames = 0
        self.stats = {
            k: _Stats(f["dtype"] in ("image", "video"))
            for k, f in self.features.items()
            if f["dtype"] not in ("string",)
        }
        self._file, self._file_bytes, self._writer = 0, 0.0, None

    # -- context manager: abort on error ----------------------------------------------------
    def __enter__(self) -> LeRobotDatasetWriter:
        return self

    def __exit__(self, exc_type: Any, *_: Any) -> None:
        if exc_type is None:
            self.close()
        else:
            self.abort()

    def abort(self) -> None:
        """Drop everything written so far; ``root`` is left as it was."""
        if self._writer is not None:
            self._writer.close()
            self._writer = None
        shutil.rmtree(self.tmp, ignore_errors=True)

    # -- episodes -----------------------------------------------------------------------------
    def _check(self, frames: Mapping[str, np.ndarray]) -> int:
        wanted = [k for k in self.features if k not in DEFAULT_FEATURES]
        missing = sorted(set(wanted) - set(frames))
        extra = sorted(set(frames) - set(wanted))
        if missing or extra:
            raise KeyError(f"episode frames: missing features {missing}, unknown features {extra}")
        lengths = {k: len(v) for k, v in frames.items()}
        if len(set(lengths.values())) != 1 or 0 in lengths.values():
            raise ValueError(f"episode frames must share one length T >= 1, got {lengths}")
        for k, v in frames.items():
            f = self.features[k]
            want = tuple(f["shape"]) if tuple(f["shape"]) != (1,) else ()
            if v.shape[1:] not in (want, tuple(f["shape"])):
                raise ValueError(f"feature {k!r}: frames of shape {v.shape[1:]}, expected {want}")
        return next(iter(lengths.values()))

    def _task_index(self, task: str) -> int:
        if task not in self.tasks:
            self.tasks.append(task)
        return self.tasks.index(task)

    def _columns(self, frames: Mapping[str, np.ndarray], t: int, ep: int, task: int) -> pa.Table:
        cols: dict[str, Any] = {}
        for k, f in self.features.items():
            if f["dtype"] == "video":
                continue
            if k in frames and f["dtype"] == "image":
                name = f"episode-{ep:06d}/frame-{{:06d}}.png"
                cols[k] = [
                    {"bytes": _png(x), "path": name.format(i)} for i, x in enumerate(frames[k])
                ]
            elif k in frames:
                v = np.asarray(frames[k])
                cols[k] = v.reshape(t) if tuple(f["shape"]) == (1,) else list(v.reshape(t, -1))
        cols["timestamp"] = np.arange(t, dtype=np.float32) / np.float32(self.fps)
        cols["frame_index"] = np.arange(t, dtype=np.int64)
        cols["episode_index"] = np.full(t, ep, dtype=np.int64)
        cols["index"] = np.arange(self.frames, self.frames + t, dtype=np.int64)
        cols["task_index"] = np.full(t, task, dtype=np.int64)
        return pa.table(cols, schema=self.schema)

    def _write_table(self, table: pa.Table) -> int:
        if self._writer is not None and self._file_bytes + table.nbytes > self.data_file_bytes:
            self._writer.close()
            self._writer, self._file, self._file_bytes = None, self._file + 1, 0.0
        if self._writer is None:
            path = self.tmp / chunk_path(DATA_PATH, self._file)
            path.parent.mkdir(parents=True, exist_ok=True)
            self._writer = pq.ParquetWriter(path, self.schema, compression="snappy")
        self._writer.write_table(table)
        self._file_bytes += table.nbytes
        return self._file

    def add_episode(
        self,
        frames: Mapping[str, np.ndarray],
        task: str,
        extra: Mapping[str, Any] | None = None,
    ) -> int:
        """Append one episode; returns its ``episode_index``.

        Args:
            frames: feature -> ``(T, *shape)`` (``(T,)`` for shape ``[1]``); images and videos
                ``uint8 (T, H, W, 3)``.
            task: the instruction of every frame.
            extra: additional columns of the episode's row in ``meta/episodes`` (e.g. a skill).
        """
        t = self._check(frames)
        ep = len(self.episodes)
        task_index = self._task_index(task)
        table = self._columns(frames, t, ep, task_index)
        file = self._write_table(table)
        row: dict[str, Any] = {
            "episode_index": ep,
            "tasks": [task],
            "length": t,
            "data/chunk_index": file // 1000,
            "data/file_index": file % 1000,
            "dataset_from_index": self.frames,
            "dataset_to_index": self.frames + t,
        }
        for key in self.video_keys:
            rel = chunk_path(VIDEO_PATH, ep, video_key=key)
            (self.tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            encode_frames(self.tmp / rel, np.asarray(frames[key]), self.fps, lossless=self.lossless)
            row |= {
                f"videos/{key}/chunk_index": ep // 1000,
                f"videos/{key}/file_index": ep % 1000,
                f"videos/{key}/from_timestamp": 0.0,
                f"videos/{key}/to_timestamp": t / self.fps,
            }
        row |= {"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0, **(extra or {})}
        for k, st in self.stats.items():
            st.update(np.asarray(frames[k]) if k in frames else table[k].to_numpy())
        self.episodes.append(row)
        self.frames += t
        return ep

    # -- finishing ----------------------------------------------------------------------------
    def _info(self) -> dict[str, Any]:
        features = json.loads(json.dumps(self.features))
        for key in self.video_keys:
            features[key]["info"] = video_info(
                tuple(features[key]["shape"][:2]), self.fps, lossless=self.lossless
            )
        return {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": len(self.episodes),
            "total_frames": self.frames,
            "total_tasks": len(self.tasks),
            "chunks_size": 1000,
            "data_files_size_in_mb": int(self.data_file_bytes / 2**20),
            "video_files_size_in_mb": 200,
            "fps": self.fps,
            "splits": {"train": f"0:{len(self.episodes)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if self.video_keys else None,
            "features": features,
        }

    def close(self) -> Path:
        """Write the metadata and move the dataset into place; returns ``root``."""
        if not self.episodes:
            self.abort()
            raise ValueError(f"{self.root}: no episodes were added; nothing written")
        try:
            self._writer.close()
            self._writer = None
            meta = self.tmp / INFO_PATH
            meta.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(tasks_table(self.tasks), self.tmp / TASKS_PATH)
            episodes = self.tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
            episodes.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.Table.from_pylist(self.episodes), episodes)
            stats = {k: st.result() for k, st in self.stats.items()}
            (self.tmp / STATS_PATH).write_text(json.dumps(stats, indent=4))
            meta.write_text(json.dumps(self._info(), indent=4))
            self._commit()
        except BaseException:
            self.abort()
            raise
        return self.root

    def _commit(self) -> None:
        for path in [*self.tmp.rglob("*"), self.tmp]:
            if path.is_file():
                fd = os.open(path, os.O_RDONLY)
                os.fsync(fd)
                os.close(fd)
        old = None
        if self.root.exists():  # overwrite: move the old one aside, then swap
            old = self.root.parent / f".{self.root.name}.old-{uuid.uuid4().hex[:8]}"
            self.root.rename(old)
        self.tmp.rename(self.root)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
