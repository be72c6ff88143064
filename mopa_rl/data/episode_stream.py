"""Episodes of several MS-HAB files, in order, read in this process or by worker processes.

Decoding the gzip-compressed images is the cost of a conversion (h5py decodes on one core at about
110 MB/s of raw pixels here), so ``num_workers > 0`` spreads the reads over processes. Workers
decode the pixels straight into *slots* of a scratch file that both sides memory-map, so images
never go through pickling; only the small arrays (state, actions, flags) do. At most
``2 * num_workers`` episodes are in flight (one slot each), which keeps memory bounded, and
episodes come back in source order, which keeps the conversion deterministic.
"""

from __future__ import annotations

import multiprocessing
from collections import deque
from collections.abc import Iterator, Sequence
from concurrent.futures import Future, ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mopa_rl.data.errors import DemoFormatError
from mopa_rl.data.mshab_reader import Episode, MSHABReader
from mopa_rl.data.schema import StateLayout
from mopa_rl.embodiment import Embodiment

__all__ = ["SourceScan", "scan_sources", "stream_episodes"]


@dataclass(frozen=True)
class SourceScan:
    """One validated source file: its skill, number of episodes and frames, longest episode."""

    path: Path
    skill: str
    episodes: int
    frames: int
    max_length: int
    image_hw: tuple[int, int]


def scan_sources(
    sources: Sequence[Path],
    cameras: Sequence[str],
    embodiment: Embodiment,
    state_layout: StateLayout | None = None,
) -> list[SourceScan]:
    """Validate every file's layout (h5 metadata only); raises on the first problem."""
    scans: list[SourceScan] = []
    for path in sources:
        with MSHABReader(
            path,
            cameras=cameras,
            embodiment=embodiment,
            warn_held=False,
            state_layout=state_layout,
        ) as r:
            if scans and r.image_hw != scans[0].image_hw:
                raise DemoFormatError(
                    path,
                    f"image size {r.image_hw} differs from {scans[0].path}'s {scans[0].image_hw}",
                )
            longest = max(t.length for t in r.trajectories)
            scans.append(SourceScan(path, r.skill, len(r), r.num_frames, longest, r.image_hw))
    return scans


def _slot_views(
    slot: np.ndarray, cameras: Sequence[str], frames: int, hw: tuple[int, int]
) -> dict[str, np.ndarray]:
    """Camera -> ``uint8 (frames, H, W, 3)`` views laid one after another in ``slot``."""
    size = frames * hw[0] * hw[1] * 3
    return {
        c: slot[i * size : (i + 1) * size].reshape(frames, *hw, 3) for i, c in enumerate(cameras)
    }


# Per worker process: one open reader per file, one mapping of the slot file.
_WORKER_READERS: dict[str, MSHABReader] = {}
_WORKER_SLOTS: dict[str, np.ndarray] = {}


def _read_in_worker(
    path: str,
    index: int,
    slots: tuple[str, tuple[int, int]],
    slot: int,
    cameras: tuple[str, ...],
    embodiment: Embodiment,
    held_tolerance: float,
    state_layout: StateLayout | None = None,
) -> Episode:
    reader = _WORKER_READERS.get(path)
    if reader is None:
        reader = MSHABReader(
            path,
            cameras=cameras,
            embodiment=embodiment,
            held_tolerance=held_tolerance,
            warn_held=False,
            state_layout=state_layout,
        )
        _WORKER_READERS[path] = reader
    slot_file, shape = slots
    if slot_file not in _WORKER_SLOTS:
        _WORKER_SLOTS[slot_file] = np.memmap(slot_file, dtype=np.uint8, mode="r+", shape=shape)
    frames = reader.trajectories[index].length + 1
    out = _slot_views(_WORKER_SLOTS[slot_file][slot], cameras, frames, reader.image_hw)
    episode = reader.read(index, out=out)
    episode.images = {}  # the pixels stay in the slot; the parent maps them
    return episode


def _serial(
    scans: Sequence[SourceScan],
    cameras: Sequence[str],
    embodiment: Embodiment,
    tol: float,
    state_layout: StateLayout | None,
) -> Iterator[tuple[int, Episode]]:
    for s, scan in enumerate(scans):
        with MSHABReader(
            scan.path,
            cameras=cameras,
            embodiment=embodiment,
            held_tolerance=tol,
            warn_held=False,
            state_layout=state_layout,
        ) as reader:
            for i in range(len(reader)):
                yield s, reader.read(i)


def stream_episodes(
    scans: Sequence[SourceScan],
    cameras: Sequence[str],
    embodiment: Embodiment,
    *,
    held_tolerance: float,
    num_workers: int = 0,
    scratch: Path | None = None,
    state_layout: StateLayout | None = None,
) -> Iterator[tuple[int, Episode]]:
    """``(source index, episode)`` for every episode of every source, in order.

    With workers, ``scratch`` is the folder of the slot file (removed when the stream ends); an
    episode's images are valid until the next one is requested.
    """
    if num_workers < 0:
        raise ValueError(f"num_workers must be >= 0, got {num_workers}")
    if num_workers == 0 or not cameras:  # decoding images is what the workers are for
        yield from _serial(scans, cameras, embodiment, held_tolerance, state_layout)
        return
    if scratch is None:
        raise ValueError("stream_episodes needs a scratch folder when num_workers > 0")
    hw = scans[0].image_hw
    n_slots = 2 * num_workers
    slot_bytes = (max(s.max_length for s in scans) + 1) * hw[0] * hw[1] * 3 * len(cameras)
    slot_file = scratch / "decode-slots.bin"
    slots = np.memmap(slot_file, dtype=np.uint8, mode="w+", shape=(n_slots, slot_bytes))
    jobs = deque((s, i) for s, scan in enumerate(scans) for i in range(scan.episodes))
    free = deque(range(n_slots))
    # spawn: workers must not inherit this process's open HDF5 handles
    context = multiprocessing.get_context("spawn")
    try:
        with ProcessPoolExecutor(num_workers, mp_context=context) as pool:
            pending: deque[tuple[int, int, Future[Episode]]] = deque()
            in_use: int | None = None
            while jobs or pending:
                if in_use is not None:
                    free.append(in_use)  # the caller is done with the previous episode
                    in_use = None
                while jobs and free:
                    s, i = jobs.popleft()
                    slot = free.popleft()
                    spec = (str(slot_file), (n_slots, slot_bytes))
                    args = (
                        str(scans[s].path),
                        i,
                        spec,
                        slot,
                        tuple(cameras),
                        embodiment,
                        held_tolerance,
                        state_layout,
                    )
                    pending.append((s, slot, pool.submit(_read_in_worker, *args)))
                s, slot, future = pending.popleft()
                episode = future.result()
                episode.images = _slot_views(slots[slot], cameras, episode.length + 1, hw)
                in_use = slot
                yield s, episode
    finally:
        del slots
        slot_file.unlink(missing_ok=True)
