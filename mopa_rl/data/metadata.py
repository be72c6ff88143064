"""What a demo buffer knows besides its rows: the episode table, skill and instruction tables,
normalization statistics and provenance. Stored as json next to the memory-mapped rows.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from mopa_rl.normalization import NormStats

__all__ = ["DemoMetadata", "EpisodeTable"]

_COLUMNS = ("start", "length", "skill_id", "instruction_id")


@dataclass
class EpisodeTable:
    """One entry per episode, indexed by the global ``episode_id``.

    Attributes:
        start: first storage row of each episode ``int64 (E,)``; its rows are contiguous.
        length: number of stored rows (actions) ``int64 (E,)``.
        skill_id, instruction_id: ``int64 (E,)``.
        source: ``"<file>#<traj>"`` per episode, to trace a sample back to its origin.
        seed: the episode's reset seed (``None`` when unknown).
    """

    start: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int64))
    length: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int64))
    skill_id: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int64))
    instruction_id: torch.Tensor = field(default_factory=lambda: torch.zeros(0, dtype=torch.int64))
    source: list[str] = field(default_factory=list)
    seed: list[int | None] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.source)

    def add(
        self,
        start: int,
        length: int,
        skill_id: int,
        instruction_id: int,
        source: str,
        seed: int | None,
    ) -> int:
        """Append one episode; returns its ``episode_id``."""
        for name, value in zip(_COLUMNS, (start, length, skill_id, instruction_id), strict=True):
            setattr(
                self,
                name,
                torch.cat([getattr(self, name), torch.tensor([value], dtype=torch.int64)]),
            )
        self.source.append(source)
        self.seed.append(seed)
        return len(self) - 1

    def to_json(self) -> dict[str, list[Any]]:
        return {name: getattr(self, name).tolist() for name in _COLUMNS} | {
            "source": list(self.source),
            "seed": list(self.seed),
        }

    @classmethod
    def from_json(cls, data: dict[str, list[Any]]) -> EpisodeTable:
        columns = {
            name: torch.tensor(data[name], dtype=torch.int64).reshape(-1) for name in _COLUMNS
        }
        return cls(**columns, source=list(data["source"]), seed=list(data["seed"]))

    def slice_from(self, first: int) -> EpisodeTable:
        """The episodes ``first, first + 1, ...`` (e.g. the appended ones)."""
        columns = {name: getattr(self, name)[first:].clone() for name in _COLUMNS}
        return EpisodeTable(**columns, source=self.source[first:], seed=self.seed[first:])

    def extend(self, other: EpisodeTable) -> None:
        for name in _COLUMNS:
            setattr(self, name, torch.cat([getattr(self, name), getattr(other, name)]))
        self.source.extend(other.source)
        self.seed.extend(other.seed)


@dataclass
class DemoMetadata:
    """Everything about a converted buffer that is not a row.

    Attributes:
        key: the cache key of the converted sources.
        path: the cache entry folder.
        sources: per source file: fingerprint, skill, number of episodes and frames.
        skills: skill names; ``skill_id`` indexes it.
        instructions: instruction strings; ``instruction_id`` indexes it.
        cameras: camera names, in order; image_hw: ``(H, W)`` (``None`` without cameras: state-only
            demos, or a buffer converted with ``cameras=[]``).
        episodes: the :class:`EpisodeTable`.
        norm_stats: ``{"state": NormStats, "action": NormStats}`` over the converted demonstrations.
        num_frames: number of converted rows.
        state_layout: the datasets of the state, in order (:meth:`StateLayout.to_dict`; ``None``
            in entries converted before it was recorded: MS-HAB's 42-D layout).
        built: whether this process converted the sources (False: reused from the cache).
    """

    key: str
    path: Path
    sources: list[dict[str, Any]]
    skills: list[str]
    instructions: list[str]
    cameras: tuple[str, ...]
    image_hw: tuple[int, int] | None
    state_dim: int
    action_dim: int
    embodiment: str
    episodes: EpisodeTable
    norm_stats: dict[str, NormStats]
    num_frames: int
    held_action_warnings: list[str] = field(default_factory=list)
    built: bool = False
    state_layout: dict[str, Any] | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "key": self.key,
            "sources": self.sources,
            "skills": self.skills,
            "instructions": self.instructions,
            "cameras": list(self.cameras),
            "image_hw": None if self.image_hw is None else list(self.image_hw),
            "state_dim": self.state_dim,
            "action_dim": self.action_dim,
            "embodiment": self.embodiment,
            "episodes": self.episodes.to_json(),
            "num_frames": self.num_frames,
            "held_action_warnings": self.held_action_warnings,
            "state_layout": self.state_layout,
        }

    def save(self, folder: Path, *, format_version: int) -> None:
        """Write ``norm_stats.json`` and ``meta.json`` (the latter last: it marks completeness)."""
        NormStats.save_json(self.norm_stats, folder / "norm_stats.json")
        data = {"format_version": format_version, **self.to_json()}
        tmp = folder / "meta.json.tmp"
        tmp.write_text(json.dumps(data))
        tmp.replace(folder / "meta.json")

    @classmethod
    def load(cls, folder: Path) -> DemoMetadata:
        data = json.loads((folder / "meta.json").read_text())
        return cls(
            key=data["key"],
            path=folder,
            sources=data["sources"],
            skills=list(data["skills"]),
            instructions=list(data["instructions"]),
            cameras=tuple(data["cameras"]),
            image_hw=None if data["image_hw"] is None else tuple(data["image_hw"]),
            state_dim=int(data["state_dim"]),
            action_dim=int(data["action_dim"]),
            embodiment=data["embodiment"],
            episodes=EpisodeTable.from_json(data["episodes"]),
            norm_stats=NormStats.load_json(folder / "norm_stats.json"),
            num_frames=int(data["num_frames"]),
            held_action_warnings=list(data.get("held_action_warnings", [])),
            state_layout=data.get("state_layout"),
        )
