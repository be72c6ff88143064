"""Building demo buffers: convert ManiSkill / MS-HAB sources once (cached), then open them zero-copy."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import torch
from torchrl.data import LazyMemmapStorage

from mopa_rl.data.append import AppendStore
from mopa_rl.data.buffer import DemoReplayBuffer
from mopa_rl.data.cache import (
    cache_key,
    default_cache_dir,
    ensure_cache_entry,
    fingerprint,
    resolve_sources,
)
from mopa_rl.data.convert import STORAGE_DIR, ConvertSpec, convert_sources
from mopa_rl.data.lerobot_format import lerobot_root
from mopa_rl.data.metadata import DemoMetadata
from mopa_rl.data.sampler import DemoSampler, SamplingMode
from mopa_rl.data.schema import StateLayout
from mopa_rl.data.source_layout import resolve_source_layout
from mopa_rl.data.storage import ShardedStorage
from mopa_rl.embodiment import Embodiment

__all__ = ["make_demo_buffer", "open_demo_buffer"]


def open_demo_buffer(
    entry: Path,
    *,
    horizon: int = 4,
    batch_size: int = 64,
    sampling: SamplingMode = "uniform",
    seed: int = 0,
    prefetch: int = 0,
    append_dir: str | Path | None = None,
    append_shard_rows: int = 50_000,
    built: bool = False,
    appended_fraction: float = 0.0,
) -> DemoReplayBuffer:
    """Open a committed cache entry (zero-copy memory maps) as a :class:`DemoReplayBuffer`."""
    meta = DemoMetadata.load(entry)
    meta.built = built
    demo = LazyMemmapStorage(meta.num_frames, scratch_dir=entry / STORAGE_DIR, existsok=True)
    demo.loads(entry / STORAGE_DIR)
    shards, store = [demo], None
    if append_dir is not None:
        store = AppendStore(append_dir, meta, shard_rows=append_shard_rows)
        views, appended, skills, instructions = store.load()
        shards.extend(views)
        meta.episodes.extend(appended)
        meta.skills, meta.instructions = skills, instructions
    return DemoReplayBuffer(
        storage=ShardedStorage(shards),
        meta=meta,
        horizon=horizon,
        sampler=DemoSampler(sampling, appended_fraction, base_rows=meta.num_frames),
        batch_size=batch_size,
        generator=torch.Generator().manual_seed(seed),
        prefetch=prefetch,
        append_store=store,
    )


def make_demo_buffer(
    paths: str | Path | Sequence[str | Path],
    horizon: int = 4,
    cache_dir: str | Path | None = None,
    batch_size: int = 64,
    *,
    cameras: Sequence[str] | None = None,
    sampling: SamplingMode = "uniform",
    seed: int = 0,
    prefetch: int = 0,
    append_dir: str | Path | None = None,
    append_shard_rows: int = 50_000,
    appended_fraction: float = 0.0,
    embodiment: str | Embodiment = "auto",
    state_layout: str | StateLayout = "auto",
    held_tolerance: float = 1e-4,
    stats_reservoir: int = 131072,
    rebuild: bool = False,
    num_workers: int = 0,
    progress: bool = True,
    on_progress: Callable[[int, int], None] | None = None,
    lerobot_mapping: Mapping[str, Any] | None = None,
    lerobot_backend: str = "pyarrow",
) -> DemoReplayBuffer:
    """Demo buffer over ManiSkill trajectory files (MS-HAB's, MiniHAB's, any ``RecordEpisode``
    output with observations), converted once and cached.

    Args:
        paths: ``.h5`` files or folders of them (a suite: one file per skill); json sidecars needed.
            Every file must resolve to the same embodiment and state layout.
        horizon: chunk length ``H``.
        cache_dir: where converted buffers live (default ``$MOPA_RL_DATA_CACHE`` or
            ``~/.cache/mopa_rl/demos``); the entry's key covers the sources and the conversion.
        batch_size: rows per ``sample()``.
        cameras: cameras to store (default: none for files without images, else the
            embodiment's, Fetch: head and hand, or every camera with ``rgb`` in the first file).
        sampling: ``"uniform"`` over steps or ``"skill_balanced"``.
        seed: seeds the buffer's generator (use a different seed per DDP rank).
        prefetch: 1 samples the next batch in a background thread (0 or 1: order stays exact).
        append_dir: folder for episodes appended later (:meth:`DemoReplayBuffer.append_episode`);
            reopening it restores them.
        append_shard_rows: capacity of each append shard.
        appended_fraction: share of each batch drawn from appended rows (see :class:`DemoSampler`).
        embodiment: maps native actions to whole-body ones: ``"auto"`` (the files' robot and
            control mode, :data:`mopa_rl.embodiment.CONTROLLER_EMBODIMENTS`), a registry name or
            an instance.
        state_layout: the datasets that make the state: ``"auto"`` (MS-HAB's 42-D layout when the
            files have its keys, else ManiSkill's flat ``obs`` or every ``obs/agent`` and
            ``obs/extra`` leaf; :mod:`mopa_rl.data.source_layout`), ``"mshab"`` or a layout.
        held_tolerance: largest held (head) action accepted without a warning.
        stats_reservoir: reservoir size for the percentile estimates (:mod:`mopa_rl.data.stats`).
        rebuild: convert even if a valid cache entry exists.
        num_workers: processes decoding the h5 files during a conversion (0: this process).
        progress: show a progress bar while converting.
        on_progress: ``on_progress(frames_done, frames_total)`` after each converted episode.
        lerobot_mapping: for a LeRobot dataset folder (``paths`` is one folder with
            ``meta/info.json``; docs/lerobot.md): where its cameras, state and action live
            (:class:`~mopa_rl.data.lerobot_mapping.LeRobotMapping` fields).
        lerobot_backend: ``"pyarrow"`` (our reader) or ``"lerobot"`` (the lerobot package).
    """

    def open_entry(entry: Path, built: bool) -> DemoReplayBuffer:
        # The same buffer options whether the cache entry came from a LeRobot folder or h5 files.
        return open_demo_buffer(
            entry,
            horizon=horizon,
            batch_size=batch_size,
            sampling=sampling,
            seed=seed,
            prefetch=prefetch,
            append_dir=append_dir,
            append_shard_rows=append_shard_rows,
            built=built,
            appended_fraction=appended_fraction,
        )

    if (lerobot := lerobot_root(paths)) is not None:
        # Imported here: it needs pyarrow (the optional `lerobot` extra).
        from mopa_rl.data.lerobot_import import ensure_lerobot_entry

        entry, built = ensure_lerobot_entry(
            lerobot,
            embodiment=embodiment,
            cameras=cameras,
            mapping=lerobot_mapping,
            backend=lerobot_backend,
            cache_dir=cache_dir,
            stats_reservoir=stats_reservoir,
            rebuild=rebuild,
            progress=progress,
        )
        return open_entry(entry, built)
    sources = resolve_sources(paths)
    layout = resolve_source_layout(sources, embodiment, state_layout)
    emb = layout.embodiment
    if cameras is None:
        # None in a state-only file; else the embodiment's (MS-HAB: head and hand; the scan names
        # a missing one), or for an embodiment without cameras the file's ("base_camera").
        cameras = (emb.cameras or layout.cameras) if layout.cameras else ()
    spec = ConvertSpec(
        tuple(cameras),
        emb,
        held_tolerance,
        stats_reservoir,
        None if layout.state.name == "mshab" else layout.state,
    )
    fingerprints = [fingerprint(p) for p in sources]
    key = cache_key(fingerprints, spec.params())
    root = Path(cache_dir).expanduser() if cache_dir is not None else default_cache_dir()

    def build(tmp: Path) -> None:
        convert_sources(
            sources,
            tmp,
            key=key,
            fingerprints=fingerprints,
            spec=spec,
            num_workers=num_workers,
            progress=progress,
            on_episode=on_progress,
        )

    entry, built = ensure_cache_entry(root, key, build, rebuild=rebuild)
    return open_entry(entry, built)
