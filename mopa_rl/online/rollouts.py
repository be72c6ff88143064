"""One iteration's rollouts on disk: staged atomically, then appended to the replay buffer.

A DAgger iteration first writes everything it collected to ``ITER/rollouts/`` (a memory-mapped
TensorDict of all steps plus ``episodes.json``), renamed into place only when complete. The
buffer's append folder is derived data: if a killed run left it ahead of the last finished
iteration, it is rebuilt from the staged rollouts of the finished iterations.
"""

from __future__ import annotations

import json
import shutil
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import torch
from tensordict import TensorDict, TensorDictBase

from mopa_rl.keys import (
    ACTION_KEY,
    DEMONSTRATOR_CHUNK_KEY,
    DEMONSTRATOR_CHUNK_STEPS_KEY,
    LABEL_CHUNK_IS_PAD_KEY,
    LABEL_CHUNK_KEY,
    STATE_KEY,
    image_key,
)

from .collection import Trajectory
from .mixture import BY_DEMONSTRATOR_KEY, DEMONSTRATOR_ACTION_KEY

__all__ = ["LABELS", "StagedEpisode", "load_rollouts", "stage_rollouts", "to_buffer_episode"]

#: What a staged state is labelled with: the demonstrator's action, that plus its next-H-step
#: chunk from the state, or the rollout's own action (successful episodes only).
LABELS = ("demonstrator", "demonstrator_chunk", "self")

_FLAGS = ("terminated", "truncated", "success", "fail")


@dataclass(frozen=True)
class StagedEpisode:
    """Bookkeeping of one staged episode (rows ``start:start + length`` of the staged data)."""

    skill: str
    instruction: str
    seed: int
    success: bool
    length: int
    start: int
    demonstrator_share: float
    """Fraction of its steps that executed the demonstrator's action."""


def to_buffer_episode(traj: Trajectory, cameras: Sequence[str], labels: str) -> TensorDictBase:
    """The rows the buffer stores for ``traj`` (batch ``(T,)``).

    ``labels="demonstrator"``: each visited state with the demonstrator's action for it (DAgger);
    ``"demonstrator_chunk"``: also with the demonstrator's own next ``H`` actions from it
    (``("label", "chunk")`` and its padding, which training then uses as the state's chunk);
    ``"self"``: with the action the rollout executed (self-imitation of successful episodes).
    Flags are the step's outcomes (``("next", flag)``), as in the MS-HAB format.
    """
    if labels not in LABELS:
        raise ValueError(f"labels must be one of {list(LABELS)}, got {labels!r}")
    d = traj.data
    action = d.get(ACTION_KEY if labels == "self" else DEMONSTRATOR_ACTION_KEY)
    out = TensorDict(
        {STATE_KEY: d.get(STATE_KEY), ACTION_KEY: action.float()}, batch_size=[traj.length]
    )
    if labels == "demonstrator_chunk":
        chunk = d.get(DEMONSTRATOR_CHUNK_KEY, None)
        if chunk is None:
            raise KeyError(
                f"labels='demonstrator_chunk' needs {DEMONSTRATOR_CHUNK_KEY!r} in the rollouts: "
                "collect with label_horizon=H (the collector's DemonstratorLabel(horizon=H))"
            )
        steps = d.get(DEMONSTRATOR_CHUNK_STEPS_KEY).reshape(traj.length, 1)
        out.set(LABEL_CHUNK_KEY, chunk.float())
        out.set(LABEL_CHUNK_IS_PAD_KEY, torch.arange(chunk.shape[1]) >= steps)
    for cam in cameras:
        out.set(image_key(cam), d.get(image_key(cam)))
    for flag in _FLAGS:
        out.set(flag, d.get(("next", flag)).reshape(traj.length).bool())
    return out


def stage_rollouts(
    path: Path,
    trajectories: Sequence[Trajectory],
    skills: Sequence[str],
    cameras: Sequence[str],
    labels: str,
) -> list[StagedEpisode]:
    """Write the episodes to keep (all with demonstrator labels; the successful ones with
    ``"self"``) to ``path`` atomically; returns their records."""
    keep = [t for t in trajectories if labels != "self" or t.success]
    episodes, rows, start = [], [], 0
    for t in keep:
        rows.append(to_buffer_episode(t, cameras, labels))
        by_demonstrator = t.data.get(BY_DEMONSTRATOR_KEY, None)
        share = float(by_demonstrator.float().mean()) if by_demonstrator is not None else 0.0
        skill = skill_of(t.instruction, skills)
        episodes.append(
            StagedEpisode(skill, t.instruction, t.seed, t.success, t.length, start, share)
        )
        start += t.length
    tmp = path.with_name(path.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    if rows:
        torch.cat(rows).memmap_(tmp / "data")
    (tmp / "episodes.json").write_text(json.dumps([asdict(e) for e in episodes], indent=1))
    shutil.rmtree(path, ignore_errors=True)
    tmp.rename(path)
    return episodes


def load_rollouts(path: Path) -> tuple[TensorDictBase | None, list[StagedEpisode]]:
    """The staged data (memory-mapped, ``None`` when nothing was kept) and its episode records."""
    meta = path / "episodes.json"
    if not meta.is_file():
        raise FileNotFoundError(f"{path}: no staged rollouts (episodes.json missing)")
    episodes = [StagedEpisode(**_renamed_fields(e)) for e in json.loads(meta.read_text())]
    data = TensorDict.load_memmap(path / "data") if episodes else None
    return data, episodes


def _renamed_fields(record: dict) -> dict:
    """An ``episodes.json`` record with its older field names updated (``expert_share``, from
    before the scripted demonstrators were renamed)."""
    if "expert_share" in record:
        record = {**record}
        record["demonstrator_share"] = record.pop("expert_share")
    return record


def skill_of(instruction: str, skills: Sequence[str]) -> str:
    """The env id of ``skills`` whose instruction is ``instruction``."""
    from mopa_rl.envs.minihab import SKILLS

    matches = [s for s in skills if s in SKILLS and SKILLS[s].instruction == instruction]
    if len(matches) != 1:
        raise ValueError(
            f"instruction {instruction!r} matches {len(matches)} of the skills {list(skills)}"
        )
    return matches[0]
