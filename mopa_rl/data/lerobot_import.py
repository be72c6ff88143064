"""Import a LeRobot v3.0 dataset into the demo buffer that training samples from.

:func:`~mopa_rl.data.factory.make_demo_buffer` given a LeRobot dataset folder (``meta/info.json``)
lands here. The dataset is converted once into a cache entry of exactly the layout
:func:`~mopa_rl.data.factory.make_demo_buffer` builds from trajectory files (a memory-mapped
TorchRL ``LazyMemmapStorage`` plus ``meta.json`` and ``norm_stats.json``, committed by one rename:
:mod:`mopa_rl.data.cache`), which the factory then opens with
:func:`~mopa_rl.data.factory.open_demo_buffer`. So sampling, chunking, appending (DAgger) and
resuming behave as for any other demo buffer.

Readers (``backend``): ``"pyarrow"`` (default, :mod:`mopa_rl.data.lerobot_reader`) needs only
the ``lerobot`` extra; ``"lerobot"`` reads through the ``lerobot`` package (and TorchRL's
``LeRobotDatasetAdapter`` when it is usable): :mod:`mopa_rl.data.lerobot_native`.

Each episode's instruction is its task (one task per episode: the buffer stores instructions per
episode); its skill is ``meta/episodes``' ``mopa_rl/skill`` when a mopa-rl export wrote it, else
the task string.
"""

from __future__ import annotations

import hashlib
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any, Literal

import numpy as np
import torch
from torchrl.data import LazyMemmapStorage
from tqdm import tqdm

from mopa_rl.data.cache import (
    FORMAT_VERSION,
    SourceFingerprint,
    cache_key,
    default_cache_dir,
    ensure_cache_entry,
)
from mopa_rl.data.convert import STORAGE_DIR, episode_rows
from mopa_rl.data.lerobot_format import INFO_PATH, SEED_COLUMN, SKILL_COLUMN, SOURCE_COLUMN
from mopa_rl.data.lerobot_mapping import (
    LeRobotLayout,
    LeRobotMapping,
    LeRobotMappingError,
    resolve_layout,
)
from mopa_rl.data.lerobot_reader import LeRobotDatasetReader, LeRobotEpisode
from mopa_rl.data.metadata import DemoMetadata, EpisodeTable
from mopa_rl.data.pages import release_pages
from mopa_rl.data.stats import StreamingStats
from mopa_rl.embodiment import Embodiment, get_embodiment

__all__ = ["LeRobotMappingError", "convert_lerobot", "ensure_lerobot_entry", "lerobot_fingerprint"]

Backend = Literal["pyarrow", "lerobot"]


def lerobot_fingerprint(root: Path) -> SourceFingerprint:
    """Size and newest mtime of every file, and the digest of ``info.json``: the cache key."""
    files = [p for p in root.rglob("*") if p.is_file()]
    info = root / INFO_PATH
    return SourceFingerprint(
        path=str(root),
        size=sum(p.stat().st_size for p in files),
        mtime_ns=max(p.stat().st_mtime_ns for p in files),
        json_size=info.stat().st_size,
        json_mtime_ns=info.stat().st_mtime_ns,
        json_sha256=hashlib.sha256(info.read_bytes()).hexdigest(),
    )


def _images(frames: np.ndarray, channels_first: bool) -> torch.Tensor:
    """``uint8 (T, H, W, 3)`` (or ``(T, 3, H, W)``) -> ``uint8 (T, 3, H, W)``."""
    x = torch.from_numpy(np.ascontiguousarray(frames))
    if x.dtype != torch.uint8:  # the lerobot reader gives floats in [0, 1]
        x = (x.float() * 255.0).round().clamp(0, 255).to(torch.uint8)
    return x if channels_first else x.permute(0, 3, 1, 2).contiguous()


def _flags(ep: LeRobotEpisode, layout: LeRobotLayout) -> dict[str, torch.Tensor]:
    t = ep.length
    got = {
        name: torch.from_numpy(ep.frames[key].reshape(t).astype(bool))
        for name, key in layout.flags.items()
    }
    zeros = torch.zeros(t, dtype=torch.bool)
    # A dataset with only next.done (lerobot's usual flag) ends its episodes by termination.
    terminated = got.get("terminated", got.get("done", zeros))
    return {
        "terminated": terminated.clone(),
        "truncated": got.get("truncated", zeros).clone(),
        "success": got.get("success", zeros).clone(),
        "fail": got.get("fail", zeros).clone(),
    }


def _episode_tensors(
    ep: LeRobotEpisode, layout: LeRobotLayout, emb: Embodiment, where: str
) -> tuple[dict[str, torch.Tensor], torch.Tensor, torch.Tensor]:
    images = {c: _images(ep.frames[k], layout.channels_first) for c, k in layout.cameras.items()}
    state = torch.from_numpy(ep.frames[layout.state_key].astype(np.float32, copy=False))
    action = torch.from_numpy(ep.frames[layout.action_key].astype(np.float32, copy=False))
    if layout.native_action:
        action = emb.from_robot_action(action).contiguous()
    for key, value in ((layout.state_key, state), (layout.action_key, action)):
        if not torch.isfinite(value).all():
            raise LeRobotMappingError(
                f"{where}: episode {ep.index}: feature {key!r} has non-finite values"
            )
    return images, state, action


def _episode_info(ep: LeRobotEpisode, root: Path) -> tuple[str, str, str, int | None]:
    """``(instruction, skill, source, seed)`` of one episode."""
    tasks = set(ep.tasks)
    if len(tasks) != 1:
        raise LeRobotMappingError(
            f"{root}: episode {ep.index} has {len(tasks)} tasks {sorted(tasks)}; the demo buffer "
            "stores one instruction per episode"
        )
    task = ep.tasks[0]
    seed = ep.meta.get(SEED_COLUMN)
    return (
        task,
        ep.meta.get(SKILL_COLUMN) or task,
        ep.meta.get(SOURCE_COLUMN) or f"{root}#episode_{ep.index}",
        None if seed is None or int(seed) < 0 else int(seed),
    )


def convert_lerobot(
    episodes: Iterator[LeRobotEpisode],
    total: int,
    out_dir: Path,
    *,
    key: str,
    fingerprint: SourceFingerprint,
    layout: LeRobotLayout,
    embodiment: Embodiment,
    root: Path,
    stats_reservoir: int = 131072,
    progress: bool = True,
) -> DemoMetadata:
    """Write ``episodes`` (``total`` frames) into ``out_dir`` as a demo-buffer cache entry."""
    storage = LazyMemmapStorage(total, scratch_dir=out_dir / STORAGE_DIR)
    table, skills, instructions = EpisodeTable(), [], []
    stats = {
        "state": StreamingStats(layout.state_dim, reservoir_size=stats_reservoir),
        "action": StreamingStats(embodiment.action_dim, reservoir_size=stats_reservoir, seed=1),
    }
    cursor = 0
    bar = tqdm(total=total, unit="frame", desc="importing LeRobot", disable=not progress)
    for ep in episodes:
        task, skill, source, seed = _episode_info(ep, root)
        for values, value in ((skills, skill), (instructions, task)):
            if value not in values:
                values.append(value)
        images, state, action = _episode_tensors(ep, layout, embodiment, str(root))
        ids = {
            "episode_id": len(table),
            "skill_id": skills.index(skill),
            "instruction_id": instructions.index(task),
        }
        rows = episode_rows(images, state, action, _flags(ep, layout), **ids)
        t = ep.length
        storage.set(slice(cursor, cursor + t), rows)
        release_pages(storage.get(slice(cursor, cursor + t)))
        stats["state"].update(state.numpy())
        stats["action"].update(action.numpy())
        table.add(cursor, t, ids["skill_id"], ids["instruction_id"], source, seed)
        cursor += t
        bar.update(t)
    bar.close()
    if cursor != total:
        raise LeRobotMappingError(f"{root}: read {cursor} frames, meta/episodes lists {total}")
    storage.dumps(out_dir / STORAGE_DIR)
    meta = DemoMetadata(
        key=key,
        path=out_dir,
        sources=[
            {**fingerprint.to_dict(), "skill": "lerobot", "episodes": len(table), "frames": total}
        ],
        skills=skills,
        instructions=instructions,
        cameras=tuple(layout.cameras),
        image_hw=layout.image_hw,
        state_dim=layout.state_dim,
        action_dim=embodiment.action_dim,
        embodiment=embodiment.name,
        episodes=table,
        norm_stats={name: st.result() for name, st in stats.items()},
        num_frames=total,
        built=True,
    )
    meta.save(out_dir, format_version=FORMAT_VERSION)
    return meta


def _embodiment(spec: str | Embodiment | Mapping[str, Any], info: Mapping[str, Any]) -> Embodiment:
    """``"auto"``: the embodiment registered under the dataset's ``robot_type`` (our exports)."""
    if spec != "auto":
        return get_embodiment(spec)
    robot = info.get("robot_type")
    try:
        return get_embodiment(robot) if isinstance(robot, str) else get_embodiment(None)
    except (KeyError, TypeError):
        raise LeRobotMappingError(
            f"embodiment='auto': the dataset's robot_type {robot!r} is no registered embodiment; "
            "pass embodiment=NAME (mopa_rl.embodiment.register_embodiment adds one)"
        ) from None


def _episodes(root: Path, reader: LeRobotDatasetReader, keys: list[str], backend: Backend):
    if backend == "pyarrow":
        return reader.iter_episodes(keys)
    if backend == "lerobot":
        from mopa_rl.data.lerobot_native import iter_native_episodes

        return iter_native_episodes(root, keys, reader)
    raise ValueError(f"backend={backend!r}: expected 'pyarrow' or 'lerobot'")


def ensure_lerobot_entry(
    root: str | Path,
    *,
    embodiment: str | Embodiment | Mapping[str, Any] = "auto",
    cameras: Sequence[str] | None = None,
    mapping: LeRobotMapping | Mapping[str, Any] | None = None,
    backend: Backend = "pyarrow",
    cache_dir: str | Path | None = None,
    stats_reservoir: int = 131072,
    rebuild: bool = False,
    progress: bool = True,
) -> tuple[Path, bool]:
    """The demo-buffer cache entry of the LeRobot dataset at ``root``, converting it if needed.

    Returns ``(entry, built)`` for :func:`~mopa_rl.data.factory.open_demo_buffer`;
    :func:`~mopa_rl.data.factory.make_demo_buffer` does both when given a LeRobot folder.

    Args:
        embodiment: the robot whose cameras and action layout the dataset must match
            (``"auto"``: the one named by the dataset's ``robot_type``).
        cameras: cameras to store (default: the embodiment's; ``[]``: state only).
        mapping: where the cameras, state and action live (:class:`LeRobotMapping`).
        backend: ``"pyarrow"`` (our reader) or ``"lerobot"`` (the ``lerobot`` package).
        Others: as in :func:`~mopa_rl.data.factory.make_demo_buffer`.
    """
    if backend not in ("pyarrow", "lerobot"):
        raise ValueError(f"backend={backend!r}: expected 'pyarrow' or 'lerobot'")
    src = Path(root).expanduser().resolve()
    reader = LeRobotDatasetReader(src)
    emb = _embodiment(embodiment, reader.info)
    spec = LeRobotMapping.from_any(mapping)
    cams = emb.cameras if cameras is None else tuple(cameras)
    layout = resolve_layout(reader.features, emb, cams, spec, str(src))
    if reader.num_frames == 0:
        raise LeRobotMappingError(f"{src}: the dataset has no frames")
    fp = lerobot_fingerprint(src)
    params = {
        "lerobot": asdict(layout),
        "embodiment": emb.to_dict(),
        "stats_reservoir": stats_reservoir,
        "backend": backend,
    }
    key = cache_key([fp], params)
    cache = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()

    def build(tmp: Path) -> None:
        convert_lerobot(
            _episodes(src, reader, layout.keys(), backend),
            reader.num_frames,
            tmp,
            key=key,
            fingerprint=fp,
            layout=layout,
            embodiment=emb,
            root=src,
            stats_reservoir=stats_reservoir,
            progress=progress,
        )

    return ensure_cache_entry(cache, key, build, rebuild=rebuild)
