"""Episodes appended to a demo buffer after conversion (DAgger), kept outside the shared cache.

Layout of an append folder::

    <append_dir>/append_meta.json   # written atomically after every appended episode
    <append_dir>/shard-000/         # a LazyMemmapStorage scratch folder (sparse files)
    <append_dir>/shard-001/ ...

``append_meta.json`` is the commit record: it names the demo cache key the episodes extend, the full
skill and instruction tables, the appended episodes (global start rows) and each shard's number of
committed rows. Rows written after the last commit (a process killed mid-append) are ignored when
the folder is reopened. Reopened shards are read-only views of their committed rows; new episodes
of a session go to a fresh shard, and a full shard is followed by another.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from tensordict import TensorDict
from torchrl.data import LazyMemmapStorage, TensorStorage

from mopa_rl.data.cache import FORMAT_VERSION
from mopa_rl.data.metadata import DemoMetadata, EpisodeTable

__all__ = ["AppendStore"]

APPEND_META = "append_meta.json"


class AppendStore:
    """Reads and writes one append folder for the demo buffer described by ``base``."""

    def __init__(self, root: str | Path, base: DemoMetadata, *, shard_rows: int) -> None:
        if shard_rows < 1:
            raise ValueError(f"append shard_rows must be >= 1, got {shard_rows}")
        self.root = Path(root)
        self.base = base
        self.shard_rows = shard_rows
        self.shards: list[dict[str, Any]] = []
        self.root.mkdir(parents=True, exist_ok=True)

    def load(self) -> tuple[list[TensorStorage], EpisodeTable, list[str], list[str]]:
        """Committed shards (read-only views), appended episodes, full skill and instruction tables."""
        path = self.root / APPEND_META
        if not path.exists():
            return [], EpisodeTable(), list(self.base.skills), list(self.base.instructions)
        data = json.loads(path.read_text())
        if data.get("format_version") != FORMAT_VERSION or data.get("base_key") != self.base.key:
            raise ValueError(
                f"{path}: appended to demo buffer {data.get('base_key')!r} (format "
                f"{data.get('format_version')}), not to this one ({self.base.key!r}, format {FORMAT_VERSION})"
            )
        for name in ("skills", "instructions"):
            base = getattr(self.base, name)
            if data[name][: len(base)] != base:
                raise ValueError(f"{path}: its {name} table does not extend the demo buffer's")
        self.shards = [s for s in data["shards"] if s["rows"] > 0]
        views = [
            TensorStorage(TensorDict.load_memmap(self.root / s["name"])[: s["rows"]])
            for s in self.shards
        ]
        return views, EpisodeTable.from_json(data["episodes"]), data["skills"], data["instructions"]

    def new_shard(self, rows: int) -> LazyMemmapStorage:
        """A fresh shard of ``max(rows, shard_rows)`` capacity (created on its first write)."""
        name = f"shard-{len(self.shards):03d}"
        while (self.root / name).exists():  # an uncommitted shard of a killed session
            name = f"{name}x"
        capacity = max(rows, self.shard_rows)
        self.shards.append({"name": name, "rows": 0, "capacity": capacity})
        return LazyMemmapStorage(capacity, scratch_dir=self.root / name)

    def commit(
        self,
        shard_rows: list[int],
        episodes: EpisodeTable,
        skills: list[str],
        instructions: list[str],
    ) -> None:
        """Record the current rows of the append shards (``shard_rows``, in order) atomically."""
        for shard, rows in zip(self.shards, shard_rows, strict=True):
            shard["rows"] = rows
        data = {
            "format_version": FORMAT_VERSION,
            "base_key": self.base.key,
            "skills": skills,
            "instructions": instructions,
            "episodes": episodes.to_json(),
            "shards": self.shards,
        }
        tmp = self.root / (APPEND_META + ".tmp")
        tmp.write_text(json.dumps(data))
        tmp.replace(self.root / APPEND_META)
