"""Demo data benchmark: conversion throughput and peak RSS at two source sizes, and sampling
throughput of the memory-mapped buffer against random access straight into the gzip h5 (h5py).

Everything runs on MS-HAB-format files this script generates under ``out`` (deleted afterwards
unless ``keep=true``): ``templates`` distinct episodes are written with the trajectory writer
(gzip level 5, as ManiSkill), then copied chunk by chunk (``MSHABTrajectoryWriter.copy_episode``,
no recompression) until a file reaches each size. Decoding work per episode is the same as for
distinct episodes; only generation gets faster. Conversion and sampling run in child processes so
that each reports its own peak RSS, and "cold" measurements drop the files from the page cache
first (``posix_fadvise(DONTNEED)``). Prints a markdown table and writes it (plus JSON) to ``out``.

    python scripts/bench/data.py                              # 1 GB and 4 GB sources
    python scripts/bench/data.py sizes_gb=[0.5,2] train_step_ms=250
"""

from __future__ import annotations

import ctypes
import json
import math
import mmap
import multiprocessing
import os
import resource
import shutil
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import h5py
import hydra
import numpy as np
from hydra.core.config_store import ConfigStore
from omegaconf import OmegaConf

from mopa_rl.data import MSHABReader, MSHABTrajectoryWriter, make_demo_buffer
from mopa_rl.data.schema import STATE_FIELDS
from mopa_rl.data.synthetic import SYNTHETIC_ENV_INFO, write_synthetic_file
from mopa_rl.embodiment import FETCH

GB = 1e9


@dataclass
class BenchDataConfig:
    sizes_gb: list[float] = field(default_factory=lambda: [1.0, 4.0])
    """Source file sizes; conversion is measured on each, sampling on the largest."""
    episode_length: int = 200
    templates: int = 8
    """Distinct generated episodes; the rest of a file repeats their compressed chunks."""
    image_size: int = 128
    workers: list[int] = field(default_factory=lambda: [0, 2])
    """Decoding processes during conversion (each count is measured at each size)."""
    batch_size: int = 64
    horizon: int = 4
    sample_batches: int = 300
    h5_batches: int = 10
    train_step_ms: float = 100.0
    """Assumed tiny-MoPA training step at batch 64 (the model is benchmarked elsewhere)."""
    out: str = "bench_out/data"
    keep: bool = False
    seed: int = 0


ConfigStore.instance().store(name="bench_data_schema", node=BenchDataConfig)


# -- data generation ---------------------------------------------------------------------------
def make_source(template: Path, dest: Path, size_gb: float) -> Path:
    """An MS-HAB file of about ``size_gb`` built from the template's episodes."""
    with MSHABReader(template) as reader:
        records = [t.record for t in reader.trajectories]
    per_episode = template.stat().st_size / len(records)
    n = max(1, math.ceil(size_gb * GB / per_episode))
    with MSHABTrajectoryWriter(
        dest, SYNTHETIC_ENV_INFO, overwrite=True, commit_every=100
    ) as writer:
        for i in range(n):
            rec = records[i % len(records)]
            writer.copy_episode(template, f"traj_{rec['episode_id']}", {**rec, "episode_seed": i})
    return dest


def set_page_cache(paths: list[Path], state: str) -> float:
    """Make ``paths`` cold (evicted) or warm (read once); returns the resident fraction after.

    This VM reclaims idle page cache on its own (DAMON), so the fraction is measured, not assumed.
    """
    for path in paths:
        fd = os.open(path, os.O_RDONLY)
        try:
            if state == "cold":
                os.posix_fadvise(fd, 0, 0, os.POSIX_FADV_DONTNEED)  # clean, unmapped pages only
            else:
                while os.read(fd, 1 << 24):
                    pass
        finally:
            os.close(fd)
    return resident_fraction(paths)


def resident_fraction(paths: list[Path]) -> float:
    """Share of the files' pages in the page cache (``mincore``)."""
    libc = ctypes.CDLL(None, use_errno=True)
    libc.mincore.argtypes = [ctypes.c_void_p, ctypes.c_size_t, ctypes.c_void_p]
    resident = total = 0
    for path in paths:
        size = path.stat().st_size
        if size == 0:
            continue
        with open(path, "rb") as f, mmap.mmap(f.fileno(), size, prot=mmap.PROT_READ) as m:
            pages = -(-size // mmap.PAGESIZE)
            vec = np.zeros(pages, dtype=np.uint8)
            view = np.frombuffer(m, dtype=np.uint8)
            ok = libc.mincore(ctypes.c_void_p(view.ctypes.data), size, vec.ctypes.data) == 0
            del view  # the map cannot close while a view of it exists
            if not ok:
                raise OSError(ctypes.get_errno(), f"mincore failed on {path}")
            resident += int((vec & 1).sum())
            total += pages
    return resident / max(total, 1)


# -- measurements (each in a child process) ----------------------------------------------------
def _peak_rss_gb(who: int = resource.RUSAGE_SELF) -> float:
    return resource.getrusage(who).ru_maxrss * 1024 / GB  # ru_maxrss is in KiB


def convert_child(src: str, cache: str, workers: int) -> dict[str, Any]:
    start = time.perf_counter()
    buf = make_demo_buffer(src, cache_dir=cache, num_workers=workers, progress=False)
    seconds = time.perf_counter() - start
    storage = buf.meta.path / "storage"
    mm_bytes = sum(f.stat().st_size for f in storage.glob("**/*.memmap"))
    return {
        "workers": workers,
        "frames": len(buf),
        "episodes": len(buf.meta.episodes),
        "seconds": seconds,
        "peak_rss_gb": _peak_rss_gb(resource.RUSAGE_SELF),
        # the decoding workers have exited: RUSAGE_CHILDREN holds the largest one's peak
        "worker_peak_rss_gb": _peak_rss_gb(resource.RUSAGE_CHILDREN) if workers else 0.0,
        "memmap_gb": mm_bytes / GB,
    }


def sample_child(
    src: str, cache: str, batch_size: int, horizon: int, batches: int, warmup: int
) -> dict[str, Any]:
    buf = make_demo_buffer(
        src, horizon=horizon, cache_dir=cache, batch_size=batch_size, progress=False
    )
    for _ in range(warmup):
        buf.sample()
    start = time.perf_counter()
    for _ in range(batches):
        batch = buf.sample()
    seconds = time.perf_counter() - start
    assert batch.get(("vla_action", "chunk")).shape == (batch_size, horizon, FETCH.action_dim)
    return {
        "samples_per_s": batches * batch_size / seconds,
        "ms_per_batch": 1e3 * seconds / batches,
    }


def h5py_child(src: str, batch_size: int, horizon: int, batches: int, seed: int) -> dict[str, Any]:
    """What a loader without conversion does: per sample, open the trajectory and read frame t of
    both cameras, the six state datasets and actions[t : t + H] from the gzip h5."""
    rng = np.random.default_rng(seed)
    keys = [f"obs/sensor_data/{c}/rgb" for c in FETCH.cameras] + [f.key for f in STATE_FIELDS]
    with h5py.File(src, "r") as f:
        trajs = [(name, f[name]["actions"].shape[0]) for name in f]
        start = time.perf_counter()
        for _ in range(batches):
            for j in rng.integers(0, len(trajs), batch_size):
                name, length = trajs[j]
                t = int(rng.integers(0, length))
                group = f[name]
                _ = [group[k][t] for k in keys], group["actions"][t : t + horizon]
        seconds = time.perf_counter() - start
    return {
        "samples_per_s": batches * batch_size / seconds,
        "ms_per_batch": 1e3 * seconds / batches,
    }


def in_child(fn: Callable[..., dict[str, Any]], *args: Any) -> dict[str, Any]:
    """``fn(*args)`` in a fresh process (its own peak RSS; it may start worker processes)."""
    with ProcessPoolExecutor(1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return pool.submit(fn, *args).result()


# -- report ------------------------------------------------------------------------------------
def conversion_table(rows: list[dict[str, Any]]) -> str:
    lines = [
        "| source | episodes | frames | memmap | workers | convert | frames/s | source MB/s | peak RSS (main + each worker) |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        workers = f" + {r['worker_peak_rss_gb']:.2f} GB" if r["workers"] else ""
        lines.append(
            f"| {r['source_gb']:.2f} GB | {r['episodes']} | {r['frames']} | {r['memmap_gb']:.2f} GB | "
            f"{r['workers']} | {r['seconds']:.1f} s | {r['frames'] / r['seconds']:.0f} | "
            f"{r['source_gb'] * 1e3 / r['seconds']:.0f} | {r['peak_rss_gb']:.2f} GB{workers} |"
        )
    return "\n".join(lines)


def sampling_table(results: dict[str, dict[str, Any]], cfg: BenchDataConfig) -> str:
    need = cfg.batch_size / (cfg.train_step_ms / 1e3)
    lines = [
        f"| reader (batch {cfg.batch_size}, 2 cameras, H={cfg.horizon}) | page cache | samples/s | ms/batch | vs h5py | vs training need |",
        "|---|---|---|---|---|---|",
    ]
    for name, label in (
        ("buffer", "memory-mapped demo buffer"),
        ("h5py", "h5py random access (gzip h5)"),
    ):
        for cache in ("warm", "cold"):
            r = results[f"{name}_{cache}"]
            ratio = r["samples_per_s"] / results[f"h5py_{cache}"]["samples_per_s"]
            lines.append(
                f"| {label} | {cache} ({100 * r['resident']:.0f}% resident) | "
                f"{r['samples_per_s']:.0f} | {r['ms_per_batch']:.2f} | {ratio:.1f}x | "
                f"{r['samples_per_s'] / need:.1f}x |"
            )
    lines.append(
        f"| tiny MoPA training step (assumed {cfg.train_step_ms:.0f} ms) | - | {need:.0f} | {cfg.train_step_ms:.0f} | - | 1.0x |"
    )
    return "\n".join(lines)


def convert_sizes(
    cfg: BenchDataConfig, out: Path, template: Path
) -> tuple[list[dict[str, Any]], Path, Path]:
    """Conversion rows for every size and worker count; keeps the largest source and one cache."""
    conversions, largest = [], None
    for size in sorted(cfg.sizes_gb):
        if largest is not None and not cfg.keep:
            shutil.rmtree(largest[0].parents[1])
        root = out / f"src_{size:g}gb"
        src = make_source(template, root / "pick" / "013_apple.h5", size)
        for workers in cfg.workers:
            cache = root / f"cache_w{workers}"
            print(
                f"converting {src.stat().st_size / GB:.2f} GB with {workers} workers ...",
                flush=True,
            )
            row = in_child(convert_child, str(src), str(cache), workers)
            conversions.append({"source_gb": src.stat().st_size / GB, **row})
            if workers != cfg.workers[-1] and not cfg.keep:
                shutil.rmtree(cache)
        largest = (src, cache)
    return conversions, *largest


def measure_sampling(cfg: BenchDataConfig, src: Path, cache: Path) -> dict[str, dict[str, Any]]:
    """Buffer and h5py sampling, each with the page cache warm then cold (measured residency)."""
    memmaps = list(cache.glob("*/storage/**/*.memmap"))
    results = {}
    for state in ("warm", "cold"):
        print(f"sampling, page cache {state} ...", flush=True)
        resident = set_page_cache(memmaps, state)
        row = in_child(
            sample_child,
            str(src),
            str(cache),
            cfg.batch_size,
            cfg.horizon,
            cfg.sample_batches,
            5 if state == "warm" else 0,
        )
        results[f"buffer_{state}"] = {**row, "resident": resident}
        resident = set_page_cache([src], state)
        row = in_child(h5py_child, str(src), cfg.batch_size, cfg.horizon, cfg.h5_batches, cfg.seed)
        results[f"h5py_{state}"] = {**row, "resident": resident}
    return results


@hydra.main(version_base="1.3", config_path=None, config_name="bench_data_schema")
def main(cfg: BenchDataConfig) -> None:
    cfg = BenchDataConfig(**OmegaConf.to_container(cfg))
    out = Path(hydra.utils.to_absolute_path(cfg.out))
    out.mkdir(parents=True, exist_ok=True)
    print(
        f"generating {cfg.templates} template episodes of {cfg.episode_length} steps ...",
        flush=True,
    )
    template = write_synthetic_file(
        out / "template" / "t.h5",
        [cfg.episode_length] * cfg.templates,
        seed=cfg.seed,
        image_hw=(cfg.image_size,) * 2,
    )
    conversions, src, cache = convert_sizes(cfg, out, template)
    results = measure_sampling(cfg, src, cache)
    report = f"{conversion_table(conversions)}\n\n{sampling_table(results, cfg)}\n"
    print(report)
    (out / "results.md").write_text(report)
    (out / "results.json").write_text(
        json.dumps(
            {"config": asdict(cfg), "conversion": conversions, "sampling": results}, indent=1
        )
    )
    if not cfg.keep:
        for p in (out / "template", src.parents[1]):
            shutil.rmtree(p, ignore_errors=True)


if __name__ == "__main__":
    main()
