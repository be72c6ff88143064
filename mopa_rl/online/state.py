"""The typed records of a DAgger run, and their JSON form (``OUT/state.json``).

``state.json`` is what a killed run resumes from, so its layout is stable: these dataclasses
write exactly the keys earlier runs wrote, and read files without the keys added later (an
iteration record without ``checkpoint``, a state without ``best``).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["BestRecord", "DaggerState", "IterationRecord", "write_json"]


def write_json(path: Path, data: Any) -> None:
    """Write ``data`` as JSON to ``path`` atomically (a temporary file, then a rename)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


@dataclass
class IterationRecord:
    """One finished iteration; iteration 0 is the imitation start (no collection, no beta)."""

    iteration: int
    beta: float | None
    collected: dict[str, Any]
    """Rollouts, successes, frames, seconds, appended episodes/frames, per-skill counts."""
    eval: dict[str, Any]
    """The held-out evaluation report (``results.json`` content of ``OUT/iter_k``)."""
    checkpoint: str | None = None
    """The checkpoint evaluated (records of older runs do not name it)."""
    train: dict[str, Any] | None = None
    """``{"steps", "final_loss"}`` after this iteration's fine-tuning (none for iteration 0)."""

    def to_dict(self) -> dict[str, Any]:
        d = asdict(self)
        return {k: v for k, v in d.items() if not (k in ("checkpoint", "train") and v is None)}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> IterationRecord:
        try:
            return cls(
                iteration=int(d["iteration"]),
                beta=d["beta"],
                collected=d["collected"],
                eval=d["eval"],
                checkpoint=d.get("checkpoint"),
                train=d.get("train"),
            )
        except KeyError as err:
            raise ValueError(f"a DAgger iteration record lacks the key {err}: {d!r}") from err


@dataclass
class BestRecord:
    """The best iteration so far and where its checkpoint is kept."""

    iteration: int
    checkpoint: str
    """The kept copy (``OUT/iter_k/checkpoint``)."""
    source: str
    """The checkpoint it was copied from."""
    mean: float
    """Macro-mean held-out success, %."""
    mean_return: float | None


@dataclass
class DaggerState:
    """What ``OUT/state.json`` holds: the starting checkpoint, the finished iterations, the
    appended episode count and the best iteration."""

    checkpoint: str
    """The resolved imitation checkpoint the run started from (fixed for the run)."""
    checkpoint_arg: str
    """The ``checkpoint=`` argument as given (a run folder keeps continuing the same run)."""
    finished: int = 0
    appended_episodes: int = 0
    iterations: list[IterationRecord] = field(default_factory=list)
    best: BestRecord | None = None

    def records(self) -> list[dict[str, Any]]:
        """The iteration records as dicts (what :mod:`.best`'s selection rule reads)."""
        return [it.to_dict() for it in self.iterations]

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {
            "checkpoint": self.checkpoint,
            "checkpoint_arg": self.checkpoint_arg,
            "finished": self.finished,
            "appended_episodes": self.appended_episodes,
            "iterations": self.records(),
        }
        if self.best is not None:
            d["best"] = asdict(self.best)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any], source: str = "state") -> DaggerState:
        try:
            return cls(
                checkpoint=d["checkpoint"],
                checkpoint_arg=d.get("checkpoint_arg", d["checkpoint"]),
                finished=int(d["finished"]),
                appended_episodes=int(d["appended_episodes"]),
                iterations=[IterationRecord.from_dict(it) for it in d["iterations"]],
                best=BestRecord(**d["best"]) if d.get("best") else None,
            )
        except (KeyError, TypeError) as err:
            raise ValueError(f"{source}: not a DAgger state ({err!r})") from err

    @classmethod
    def load(cls, path: Path) -> DaggerState:
        try:
            data = json.loads(path.read_text())
        except json.JSONDecodeError as err:
            raise ValueError(f"{path}: not valid JSON ({err})") from err
        return cls.from_dict(data, source=str(path))

    def save(self, path: Path) -> None:
        write_json(path, self.to_dict())
