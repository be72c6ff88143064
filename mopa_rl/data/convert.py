"""Conversion of MS-HAB trajectory files into one memory-mapped TorchRL storage.

The sources are scanned first (h5 metadata only: every layout error surfaces before any heavy
work, and the total number of rows sizes the storage), then streamed episode by episode into a
:class:`~torchrl.data.LazyMemmapStorage`. At most one episode is in RAM, and the written pages are
released from this process (:mod:`mopa_rl.data.pages`), so the peak RSS does not grow with the
data. Normalization statistics are accumulated in the same pass.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch
from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage
from tqdm import tqdm

from mopa_rl.data.cache import FORMAT_VERSION, SourceFingerprint
from mopa_rl.data.episode_stream import SourceScan, scan_sources, stream_episodes
from mopa_rl.data.errors import HeldActionWarning
from mopa_rl.data.metadata import DemoMetadata, EpisodeTable
from mopa_rl.data.mshab_reader import Episode
from mopa_rl.data.pages import release_pages
from mopa_rl.data.schema import (
    EPISODE_ID_KEY,
    INSTRUCTION_ID_KEY,
    SKILL_ID_KEY,
    STEP_INDEX_KEY,
    StateLayout,
    mshab_state_layout,
)
from mopa_rl.data.stats import StreamingStats
from mopa_rl.embodiment import Embodiment
from mopa_rl.keys import (
    ACTION_KEY,
    DONE_KEY,
    FAIL_KEY,
    STATE_KEY,
    SUCCESS_KEY,
    TERMINATED_KEY,
    TRUNCATED_KEY,
    image_key,
)

__all__ = ["ConvertSpec", "convert_sources", "episode_rows"]

STORAGE_DIR = "storage"


@dataclass(frozen=True)
class ConvertSpec:
    """How sources are converted; everything here is part of the cache key.

    ``state_layout`` ``None`` is MS-HAB's 42-D layout (kept out of the key, so the entries made
    before generic files were read stay valid).
    """

    cameras: tuple[str, ...]
    embodiment: Embodiment
    held_tolerance: float = 1e-4
    stats_reservoir: int = 131072
    state_layout: StateLayout | None = None

    @property
    def state(self) -> StateLayout:
        return self.state_layout or mshab_state_layout(len(self.embodiment.virtual_joints))

    def params(self) -> dict[str, Any]:
        params = {
            "cameras": list(self.cameras),
            "embodiment": self.embodiment.to_dict(),
            "held_tolerance": self.held_tolerance,
            "stats_reservoir": self.stats_reservoir,
        }
        if self.state.name != "mshab":
            params["state_layout"] = self.state.to_dict()
        return params


def episode_rows(
    images: dict[str, torch.Tensor],
    state: torch.Tensor,
    action: torch.Tensor,
    flags: dict[str, torch.Tensor],
    *,
    episode_id: int,
    skill_id: int,
    instruction_id: int,
) -> TensorDict:
    """The ``T`` stored rows of one episode.

    Args:
        images: camera -> ``uint8 (T, 3, H, W)``.
        state: ``float32 (T, D_s)``; action: ``float32 (T, D_a)``.
        flags: ``terminated``/``truncated``/``success``/``fail`` -> ``bool (T,)``.
    """
    t = action.shape[0]
    done = flags["terminated"] | flags["truncated"]
    done[-1] = True  # the recorded trajectory ends here, whatever the env reported
    td = TensorDict(batch_size=[t])
    for cam, img in images.items():
        td.set(image_key(cam), img)
    td.set(STATE_KEY, state)
    td.set(ACTION_KEY, action)
    td.set(EPISODE_ID_KEY, torch.full((t,), episode_id, dtype=torch.int64))
    td.set(STEP_INDEX_KEY, torch.arange(t, dtype=torch.int64))
    td.set(SKILL_ID_KEY, torch.full((t,), skill_id, dtype=torch.int64))
    td.set(INSTRUCTION_ID_KEY, torch.full((t,), instruction_id, dtype=torch.int64))
    for key, name in (
        (TERMINATED_KEY, "terminated"),
        (TRUNCATED_KEY, "truncated"),
        (SUCCESS_KEY, "success"),
        (FAIL_KEY, "fail"),
    ):
        td.set(key, flags[name].reshape(t, 1))
    td.set(DONE_KEY, done.reshape(t, 1))
    return td


def _rows_from_episode(ep: Episode, cameras: Sequence[str], **ids: int) -> TensorDict:
    t = ep.length
    # Observation T has no action: rows pair observation t with action t, t < T.
    images = {c: torch.from_numpy(ep.images[c][:t]).permute(0, 3, 1, 2) for c in cameras}
    flags = {
        k: torch.from_numpy(getattr(ep, k).copy())
        for k in ("terminated", "truncated", "success", "fail")
    }
    return episode_rows(
        images, torch.from_numpy(ep.state[:t]), torch.from_numpy(ep.action), flags, **ids
    )


class _Tables:
    """Skill and instruction tables, filled as episodes arrive."""

    def __init__(self) -> None:
        self.skills: list[str] = []
        self.instructions: list[str] = []

    @staticmethod
    def _index(table: list[str], value: str) -> int:
        if value not in table:
            table.append(value)
        return table.index(value)

    def skill(self, name: str) -> int:
        return self._index(self.skills, name)

    def instruction(self, text: str) -> int:
        return self._index(self.instructions, text)


def _held_warning(
    scan: SourceScan, offenders: list[tuple[str, float]], spec: ConvertSpec
) -> str | None:
    if not offenders:
        return None
    worst = max(offenders, key=lambda o: o[1])
    message = (
        f"{scan.path}: {len(offenders)} of {scan.episodes} trajectories drive held action entries "
        f"{list(spec.embodiment.held_indices)} (max |a| = {worst[1]:.4g} in {worst[0]}, tolerance "
        f"{spec.held_tolerance}); the whole-body action drops them"
    )
    warnings.warn(message, HeldActionWarning, stacklevel=3)
    return message


def convert_sources(
    sources: Sequence[Path],
    out_dir: Path,
    *,
    key: str,
    fingerprints: Sequence[SourceFingerprint],
    spec: ConvertSpec,
    num_workers: int = 0,
    progress: bool = True,
    on_episode: Callable[[int, int], None] | None = None,
) -> DemoMetadata:
    """Convert ``sources`` into ``out_dir/storage`` plus ``meta.json`` and ``norm_stats.json``.

    ``num_workers`` processes decode the h5 files (0: this process). ``on_episode(frames_done,
    frames_total)`` is called after each episode (progress reporting).
    """
    scans = scan_sources(sources, spec.cameras, spec.embodiment, spec.state)
    total = sum(scan.frames for scan in scans)
    storage = LazyMemmapStorage(total, scratch_dir=out_dir / STORAGE_DIR)
    tables, episodes = _Tables(), EpisodeTable()
    stats = {
        "state": StreamingStats(spec.state.dim, reservoir_size=spec.stats_reservoir),
        "action": StreamingStats(
            spec.embodiment.action_dim, reservoir_size=spec.stats_reservoir, seed=1
        ),
    }
    offenders: list[list[tuple[str, float]]] = [[] for _ in scans]
    cursor = 0
    bar = tqdm(total=total, unit="frame", desc="converting demos", disable=not progress)
    stream = stream_episodes(
        scans,
        spec.cameras,
        spec.embodiment,
        held_tolerance=spec.held_tolerance,
        num_workers=num_workers,
        scratch=out_dir,
        state_layout=spec.state,
    )
    for s, ep in stream:
        if ep.head_deviation > spec.held_tolerance:
            offenders[s].append((ep.traj, ep.head_deviation))
        skill_id = tables.skill(scans[s].skill)
        ids = {
            "episode_id": len(episodes),
            "skill_id": skill_id,
            "instruction_id": tables.instruction(ep.instruction),
        }
        rows = _rows_from_episode(ep, spec.cameras, **ids)
        storage.set(slice(cursor, cursor + ep.length), rows)
        release_pages(storage.get(slice(cursor, cursor + ep.length)))
        stats["state"].update(ep.state[: ep.length])
        stats["action"].update(ep.action)
        episodes.add(
            cursor,
            ep.length,
            skill_id,
            ids["instruction_id"],
            f"{ep.source}#{ep.traj}",
            ep.episode_seed,
        )
        cursor += ep.length
        bar.update(ep.length)
        if on_episode is not None:
            on_episode(cursor, total)
    bar.close()
    storage.dumps(out_dir / STORAGE_DIR)  # TorchRL's own metadata: the storage reopens with loads()
    warned = [
        m
        for scan, off in zip(scans, offenders, strict=True)
        if (m := _held_warning(scan, off, spec))
    ]
    sources_info = [
        {**fp.to_dict(), "skill": scan.skill, "episodes": scan.episodes, "frames": scan.frames}
        for fp, scan in zip(fingerprints, scans, strict=True)
    ]
    meta = DemoMetadata(
        key=key,
        path=out_dir,
        sources=sources_info,
        skills=tables.skills,
        instructions=tables.instructions,
        cameras=tuple(spec.cameras),
        image_hw=scans[0].image_hw,
        state_dim=spec.state.dim,
        state_layout=spec.state.to_dict(),
        action_dim=spec.embodiment.action_dim,
        embodiment=spec.embodiment.name,
        episodes=episodes,
        norm_stats={name: st.result() for name, st in stats.items()},
        num_frames=total,
        held_action_warnings=warned,
        built=True,
    )
    meta.save(out_dir, format_version=FORMAT_VERSION)
    return meta
