"""Export a demo buffer (or a folder of trajectory files) as a LeRobot v3.0 dataset.

Per episode of the buffer: its ``T`` stored steps become ``T`` frames with the cameras by name
(``observation.images.<camera>``), ``observation.state``, the whole-body ``action``, the
instruction as the ``task``, the flags as ``next.*`` features (:data:`FLAG_FEATURES`), and, in
``meta/episodes``, the columns ``mopa_rl/skill``, ``mopa_rl/source`` and ``mopa_rl/seed`` (-1:
unknown) so that an import gives back the same skill table. The buffer's final observation of an
episode is not stored (it has no action), so it is not exported either.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from tqdm import tqdm

from mopa_rl.data.buffer import DemoReplayBuffer
from mopa_rl.data.factory import make_demo_buffer
from mopa_rl.data.lerobot_format import IMAGE_PREFIX, SEED_COLUMN, SKILL_COLUMN, SOURCE_COLUMN
from mopa_rl.data.lerobot_mapping import FLAG_FEATURES
from mopa_rl.data.lerobot_writer import LeRobotDatasetWriter
from mopa_rl.data.metadata import DemoMetadata
from mopa_rl.data.schema import STATE_DIM, STATE_FIELDS
from mopa_rl.embodiment import Embodiment, get_embodiment
from mopa_rl.keys import ACTION_KEY, STATE_KEY, image_key

__all__ = ["export_lerobot", "lerobot_features"]


def _state_names(dim: int, emb: Embodiment | None) -> list[str] | None:
    """The embodiment's state names when it declares them (a real robot's), MS-HAB's for its
    42-D layout, else none."""
    if emb is not None and emb.state_dim == dim:
        return list(emb.state_names)
    if dim != STATE_DIM:
        return None
    return [f"{f.name}.{i}" for f in STATE_FIELDS for i in range(f.dim)]


def lerobot_features(meta: DemoMetadata, *, video: bool) -> dict[str, dict[str, Any]]:
    """The LeRobot features of a buffer's rows (see the module docstring)."""
    features: dict[str, dict[str, Any]] = {}
    for cam in meta.cameras:
        features[IMAGE_PREFIX + cam] = {
            "dtype": "video" if video else "image",
            "shape": [*meta.image_hw, 3],
            "names": ["height", "width", "channels"],
        }
    try:
        emb: Embodiment | None = get_embodiment(meta.embodiment)
    except KeyError:  # an embodiment registered only in the process that built the buffer
        emb = None
    features["observation.state"] = {
        "dtype": "float32",
        "shape": [meta.state_dim],
        "names": _state_names(meta.state_dim, emb),
    }
    names = list(emb.action_names) if emb is not None else None
    if names is not None and len(names) != meta.action_dim:
        names = None
    features["action"] = {"dtype": "float32", "shape": [meta.action_dim], "names": names}
    for feature in FLAG_FEATURES.values():
        features[feature] = {"dtype": "bool", "shape": [1], "names": None}
    return features


def _episode_frames(buffer: DemoReplayBuffer, e: int) -> dict[str, np.ndarray]:
    ep = buffer.meta.episodes
    start, length = int(ep.start[e]), int(ep.length[e])
    rows = buffer.storage.get(torch.arange(start, start + length))
    frames = {
        IMAGE_PREFIX + cam: rows.get(image_key(cam)).permute(0, 2, 3, 1).contiguous().numpy()
        for cam in buffer.meta.cameras
    }
    frames["observation.state"] = rows.get(STATE_KEY).numpy()
    frames["action"] = rows.get(ACTION_KEY).numpy()
    for name, feature in FLAG_FEATURES.items():
        frames[feature] = rows.get(name).reshape(length).numpy()
    return frames


def export_lerobot(
    source: DemoReplayBuffer | str | Path | Sequence[str | Path],
    out: str | Path,
    *,
    fps: int = 20,
    images: Literal["image", "video"] = "image",
    lossless_video: bool = True,
    robot_type: str | None = None,
    overwrite: bool = False,
    progress: bool = False,
    **buffer_kwargs: Any,
) -> Path:
    """Write ``source`` as a LeRobot dataset at ``out``; returns ``out``.

    Args:
        source: a :class:`DemoReplayBuffer`, or ``.h5`` trajectory files / folders, converted
            first with :func:`make_demo_buffer` (``buffer_kwargs``: ``cache_dir``, ``cameras``,
            ``embodiment``, ...).
        fps: the recording rate (MS-HAB and MiniHAB control at 20 Hz).
        images: ``"image"``: PNG bytes in the parquet files (lossless, lerobot's image dtype);
            ``"video"``: one mp4 per episode and camera.
        lossless_video: with ``images="video"``, encode losslessly (H.264 RGB, qp 0).
        robot_type: recorded in ``info.json`` (default: the buffer's embodiment name).
        overwrite: replace an existing dataset at ``out`` (atomically).
    """
    if images not in ("image", "video"):
        raise ValueError(f"images={images!r}: expected 'image' or 'video'")
    if isinstance(source, DemoReplayBuffer):
        buffer = source
    else:
        buffer = make_demo_buffer(source, progress=progress, **buffer_kwargs)
    meta = buffer.meta
    writer = LeRobotDatasetWriter(
        out,
        lerobot_features(meta, video=images == "video"),
        fps=fps,
        robot_type=robot_type or meta.embodiment,
        lossless_video=lossless_video,
        overwrite=overwrite,
    )
    with writer:
        for e in tqdm(range(len(meta.episodes)), desc="exporting", disable=not progress):
            table = meta.episodes
            seed = table.seed[e]
            extra = {
                SKILL_COLUMN: meta.skills[int(table.skill_id[e])],
                SOURCE_COLUMN: table.source[e],
                SEED_COLUMN: -1 if seed is None else int(seed),
            }
            task = meta.instructions[int(table.instruction_id[e])]
            writer.add_episode(_episode_frames(buffer, e), task, extra)
    return writer.root
