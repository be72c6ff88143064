"""Writer for the MS-HAB / ManiSkill trajectory format, safe against being killed.

:class:`MSHABTrajectoryWriter` appends one episode at a time to ``<name>.h5`` + ``<name>.json`` in
exactly the layout ManiSkill's ``RecordEpisode`` writes (``traj_<id>`` groups, ``obs/...`` with
``T + 1`` frames, ``actions`` ``(T, A)`` float32, bool ``terminated/truncated/success/fail`` ``(T,)``,
optional ``env_states/{actors,articulations}/<name>`` ``(T + 1, D)`` float32 and ``rewards`` ``(T,)``
float32, ``rgb``/``depth``/``seg`` gzip-compressed at level 5; json ``env_info`` + ``episodes[]``).
With ``env_states``, ManiSkill's ``replay_trajectory`` replays a file (``--use-env-states`` or by
actions) and re-records it with other observations.

Crash safety and resume (the design):

- New episodes go to numbered *part files* in ``<name>.parts/`` (``part-000003.h5`` + ``.json``).
  A part is written under a ``.tmp`` name and renamed when complete; its json, written last, is
  the commit record. A killed process loses at most the ``commit_every`` episodes of its open part.
- :meth:`MSHABTrajectoryWriter.close` merges the finished file (if any) and the parts into
  ``<name>.h5.tmp`` (trajectory groups are copied chunk by chunk, not recompressed), then renames it
  over ``<name>.h5`` and renames the merged json over ``<name>.json``. The merged json is first
  staged in the parts folder, so a kill between the two renames is finished by the next writer.
- Opening a writer on a path with parts (an interrupted run) resumes: committed parts are kept and
  :attr:`~MSHABTrajectoryWriter.episodes` lists them (with their seeds) so a generator can skip what
  is done. Opening it on a finished file appends: episode ids continue, and the file is replaced
  atomically on close. ``overwrite=True`` starts afresh.
- Readers only ever see ``<name>.h5``/``<name>.json`` produced by a rename: never a partial file.
  One writer per file at a time (an ``flock`` on ``<name>.h5.lock``, released even on SIGKILL).
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import h5py
import numpy as np

__all__ = ["MSHABTrajectoryWriter"]

_COMPRESSED = ("rgb", "depth", "seg")
_PART = re.compile(r"^part-(\d{6})\.json$")


def _json_default(value: Any) -> Any:
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    raise TypeError(f"cannot store {type(value).__name__} in the trajectory json: {value!r}")


def _fsync(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_json_atomic(path: Path, data: Mapping[str, Any]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, default=_json_default))
    _fsync(tmp)
    tmp.replace(path)


def _traj_names(path: Path) -> list[str]:
    with h5py.File(path, "r") as f:
        return sorted(k for k in f if k.startswith("traj_"))


class MSHABTrajectoryWriter:
    """Append episodes to an MS-HAB trajectory file pair; see the module docstring for resume rules.

    Args:
        path: target ``<name>.h5`` (the json is ``<name>.json``).
        env_info: ``{"env_id", "env_kwargs", "max_episode_steps", ...}``; required for a new file,
            checked against the stored one when resuming or appending.
        commit_every: episodes per part file (what a kill can lose at most).
        compression_opts: gzip level for ``rgb``/``depth``/``seg`` (ManiSkill uses 5).
        overwrite: delete an existing file pair and any parts first.
        extra_json: further top-level json fields for a new file (e.g. ``{"source_type": ...}``).

    Use as a context manager: a clean exit merges (:meth:`close`); an exception keeps the committed
    parts for a later resume and merges nothing.
    """

    def __init__(
        self,
        path: str | Path,
        env_info: Mapping[str, Any] | None = None,
        *,
        commit_every: int = 10,
        compression_opts: int = 5,
        overwrite: bool = False,
        extra_json: Mapping[str, Any] | None = None,
    ) -> None:
        if commit_every < 1:
            raise ValueError(f"commit_every must be >= 1, got {commit_every}")
        self.path = Path(path).with_suffix(".h5")
        self.json_path = self.path.with_suffix(".json")
        self.parts_dir = self.path.with_name(self.path.stem + ".parts")
        self.commit_every = commit_every
        self.compression_opts = compression_opts
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._lock_fd = self._acquire_lock()
        self._part: h5py.File | None = None
        self._pending: list[dict[str, Any]] = []
        self._closed = False
        if overwrite:
            for p in (self.path, self.json_path):
                p.unlink(missing_ok=True)
            shutil.rmtree(self.parts_dir, ignore_errors=True)
        self.parts_dir.mkdir(exist_ok=True)
        self._recover()
        self._header, self._base = self._load_header(env_info, extra_json)
        self._committed = self._load_parts()

    # -- opening ----------------------------------------------------------------------------
    def _acquire_lock(self) -> int:
        fd = os.open(self.path.with_name(self.path.name + ".lock"), os.O_CREAT | os.O_RDWR, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            raise RuntimeError(
                f"{self.path}: another MSHABTrajectoryWriter holds this file"
            ) from None
        return fd

    def _recover(self) -> None:
        """Finish or roll back an interrupted merge; drop uncommitted part files."""
        merged = self.parts_dir / "merged.json"
        if merged.exists():
            data = json.loads(merged.read_text())
            names = sorted(f"traj_{e['episode_id']}" for e in data["episodes"])
            if self.path.exists() and _traj_names(self.path) == names:
                merged.replace(self.json_path)  # the h5 rename happened: finish the commit
                shutil.rmtree(self.parts_dir)
                self.parts_dir.mkdir()
            else:
                merged.unlink()
        self.path.with_name(self.path.name + ".tmp").unlink(missing_ok=True)
        for p in self.parts_dir.iterdir():
            committed = p.suffix == ".h5" and p.with_suffix(".json").exists()
            if p.name.endswith(".tmp") or (p.suffix == ".h5" and not committed):
                p.unlink()

    def _load_header(
        self, env_info: Mapping[str, Any] | None, extra_json: Mapping[str, Any] | None
    ) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        header_path = self.parts_dir / "header.json"
        if self.path.exists():
            if not self.json_path.exists():
                raise FileNotFoundError(
                    f"{self.path}: cannot append, its json {self.json_path} is missing"
                )
            header = json.loads(self.json_path.read_text())
            base = header.pop("episodes")
            if len(base) != len(_traj_names(self.path)):
                raise ValueError(
                    f"{self.path}: {len(base)} json episodes but a different number of trajectories"
                )
        elif header_path.exists():
            header, base = json.loads(header_path.read_text()), []
        else:
            if env_info is None:
                raise ValueError(
                    f"{self.path}: env_info is required to start a new trajectory file"
                )
            header, base = {"env_info": dict(env_info), **dict(extra_json or {})}, []
        if env_info is not None and json.loads(
            json.dumps(dict(env_info), default=_json_default)
        ) != header.get("env_info"):
            raise ValueError(
                f"{self.path}: env_info {dict(env_info)} differs from the stored {header.get('env_info')}"
            )
        _write_json_atomic(header_path, header)
        return header, base

    def _load_parts(self) -> list[tuple[Path, list[dict[str, Any]]]]:
        parts = sorted(p for p in self.parts_dir.iterdir() if _PART.match(p.name))
        return [(p.with_suffix(".h5"), json.loads(p.read_text())["episodes"]) for p in parts]

    # -- state ------------------------------------------------------------------------------
    @property
    def episodes(self) -> list[dict[str, Any]]:
        """Json records of every episode written so far (finished file, committed parts, open part)."""
        return [*self._base, *(r for _, recs in self._committed for r in recs), *self._pending]

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    def _next_id(self) -> int:
        return max((e["episode_id"] for e in self.episodes), default=-1) + 1

    def _open_part(self) -> h5py.File:
        if self._closed:
            raise RuntimeError(f"{self.path}: writer is closed")
        if self._part is None:
            index = len(self._committed)
            self._part_path = self.parts_dir / f"part-{index:06d}.h5"
            self._part = h5py.File(self._part_path.with_name(self._part_path.name + ".tmp"), "w")
        return self._part

    # -- writing ----------------------------------------------------------------------------
    def _check_obs(self, value: Any, rows: int, where: str = "obs") -> None:
        """Validate the whole obs tree before anything is written (no half-written group)."""
        if isinstance(value, Mapping):
            for k, v in value.items():
                self._check_obs(v, rows, f"{where}/{k}")
            return
        shape = np.shape(value)
        if not shape or shape[0] != rows:
            raise ValueError(
                f"{self.path}: {where} has shape {shape}, expected {rows} (T + 1) rows"
            )

    def _write_obs(self, group: h5py.Group, key: str, value: Any) -> None:
        if isinstance(value, Mapping):
            sub = group.create_group(key, track_order=True)
            for k, v in value.items():
                self._write_obs(sub, k, v)
        elif key in _COMPRESSED:
            group.create_dataset(
                key,
                data=np.asarray(value),
                compression="gzip",
                compression_opts=self.compression_opts,
            )
        else:
            group.create_dataset(key, data=np.asarray(value))

    def _write_states(self, group: h5py.Group, key: str, value: Any) -> None:
        # float32 as RecordEpisode stores them (set_state_dict reads them back as such).
        if isinstance(value, Mapping):
            sub = group.create_group(key, track_order=True)
            for k, v in value.items():
                self._write_states(sub, k, v)
        else:
            group.create_dataset(key, data=np.asarray(value, dtype=np.float32))

    @staticmethod
    def _flag(name: str, value: Any, t: int) -> np.ndarray:
        arr = np.asarray(value)
        if arr.shape != (t,):
            raise ValueError(f"{name} must have shape ({t},) (one per action), got {arr.shape}")
        return arr.astype(bool)

    def add_episode(
        self,
        obs: Mapping[str, Any],
        actions: np.ndarray,
        terminated: np.ndarray,
        truncated: np.ndarray,
        success: np.ndarray | None = None,
        fail: np.ndarray | None = None,
        *,
        episode_seed: int,
        instruction: str | None = None,
        control_mode: str = "pd_joint_delta_pos",
        reset_kwargs: Mapping[str, Any] | None = None,
        step_data: Mapping[str, np.ndarray] | None = None,
        env_states: Mapping[str, Any] | None = None,
        rewards: np.ndarray | None = None,
        **extra: Any,
    ) -> int:
        """Write one episode and return its ``episode_id``.

        Args:
            obs: nested mapping (``{"agent": {"qpos": ...}, "extra": ..., "sensor_data": ...}``) whose
                leaves have ``T + 1`` rows.
            actions: ``(T, A)`` native actions (13-D for Fetch), stored as float32.
            terminated, truncated, success, fail: ``(T,)`` flags (success/fail omitted if None).
            episode_seed: the reset seed that replays the episode.
            instruction: language instruction stored in the episode's json record.
            step_data: further per-step datasets of the trajectory group, ``(T, ...)`` each (e.g.
                ``executed_actions`` of noise-injected demos); readers that do not know them
                ignore them, as ManiSkill's do.
            env_states: the simulator state of every frame, as ManiSkill's ``get_state_dict()``
                nests it (``{"actors": {name: (T + 1, 13)}, "articulations": {name: (T + 1, D)}}``),
                stored as float32; what ``replay_trajectory`` sets.
            rewards: ``(T,)`` reward after each action, stored as float32.
            extra: further json fields of the episode record (e.g. demonstrator name, task indices).
        """
        actions = np.asarray(actions, dtype=np.float32)
        if actions.ndim != 2 or actions.shape[0] < 1:
            raise ValueError(f"actions must have shape (T, A) with T >= 1, got {actions.shape}")
        t = actions.shape[0]
        flags = {"terminated": terminated, "truncated": truncated, "success": success, "fail": fail}
        flags = {k: self._flag(k, v, t) for k, v in flags.items() if v is not None}
        self._check_obs(obs, t + 1)
        if env_states is not None:
            self._check_obs(env_states, t + 1, "env_states")
        if rewards is not None:
            rewards = np.asarray(rewards, dtype=np.float32)
            if rewards.shape != (t,):
                raise ValueError(
                    f"{self.path}: rewards must have shape ({t},) (one per action), got {rewards.shape}"
                )
        step_data = dict(step_data or {})
        for key, value in step_data.items():
            reserved = key in ("obs", "actions", "env_states", "rewards", *flags)
            if reserved or np.shape(value)[:1] != (t,):
                raise ValueError(
                    f"{self.path}: step_data[{key!r}] must be a new key with {t} (T) rows, got "
                    f"shape {np.shape(value)}" + (" (a reserved key)" if reserved else "")
                )
        episode_id = self._next_id()
        part = self._open_part()
        name = f"traj_{episode_id}"
        try:
            group = part.create_group(name, track_order=True)
            self._write_obs(group, "obs", obs)
            group.create_dataset("actions", data=actions, dtype=np.float32)
            if env_states is not None:
                self._write_states(group, "env_states", env_states)
            if rewards is not None:
                group.create_dataset("rewards", data=rewards, dtype=np.float32)
            for flag, arr in flags.items():
                group.create_dataset(flag, data=arr, dtype=bool)
            for key, value in step_data.items():
                group.create_dataset(key, data=np.asarray(value))
        except BaseException:
            if name in part:
                del part[name]  # never commit a half-written trajectory
            raise
        record: dict[str, Any] = {
            "episode_id": episode_id,
            "episode_seed": episode_seed,
            "control_mode": control_mode,
            "elapsed_steps": t,
            "reset_kwargs": dict(reset_kwargs)
            if reset_kwargs is not None
            else {"seed": episode_seed},
        }
        record.update({k: bool(v[-1]) for k, v in flags.items() if k in ("success", "fail")})
        if instruction is not None:
            record["instruction"] = instruction
        record.update(extra)
        self._pending.append(record)
        if len(self._pending) >= self.commit_every:
            self.commit()
        return episode_id

    def copy_episode(self, source: str | Path, traj: str, record: Mapping[str, Any]) -> int:
        """Copy trajectory ``traj`` of another MS-HAB file without recompressing its chunks.

        ``record`` is its json entry; the copy gets the next ``episode_id``. Returns that id.
        """
        episode_id = self._next_id()
        with h5py.File(source, "r") as src:
            src.copy(src[traj], self._open_part(), name=f"traj_{episode_id}")
            t = int(src[traj]["actions"].shape[0])
        self._pending.append({**dict(record), "episode_id": episode_id, "elapsed_steps": t})
        if len(self._pending) >= self.commit_every:
            self.commit()
        return episode_id

    def commit(self) -> None:
        """Make the open part durable (rename, then its json as the commit record)."""
        if self._part is None:
            return
        tmp = Path(self._part.filename)
        self._part.close()
        self._part = None
        _fsync(tmp)
        tmp.replace(self._part_path)
        _write_json_atomic(self._part_path.with_suffix(".json"), {"episodes": self._pending})
        self._committed.append((self._part_path, self._pending))
        self._pending = []

    # -- closing ----------------------------------------------------------------------------
    def _merge(self) -> None:
        merged = self.parts_dir / "merged.json"
        _write_json_atomic(merged, {**self._header, "episodes": self.episodes})
        tmp = self.path.with_name(self.path.name + ".tmp")
        if self.path.exists():
            shutil.copyfile(self.path, tmp)
        with h5py.File(tmp, "a" if self.path.exists() else "w") as dst:
            for part, records in self._committed:
                with h5py.File(part, "r") as src:
                    for record in records:
                        name = f"traj_{record['episode_id']}"
                        src.copy(src[name], dst, name=name)
        _fsync(tmp)
        tmp.replace(self.path)
        merged.replace(self.json_path)

    def close(self) -> None:
        """Commit, merge everything into ``<name>.h5``/``.json`` atomically, release the lock."""
        if self._closed:
            return
        self.commit()
        if self._committed:
            self._merge()
        shutil.rmtree(self.parts_dir, ignore_errors=True)
        self._release()

    def _release(self) -> None:
        self._closed = True
        self.path.with_name(self.path.name + ".lock").unlink(missing_ok=True)
        os.close(self._lock_fd)

    def __enter__(self) -> MSHABTrajectoryWriter:
        return self

    def __exit__(self, exc_type: object, *_: object) -> None:
        if exc_type is None:
            self.close()
        elif not self._closed:
            self.commit()  # keep the finished episodes for a resume; merge nothing
            self._release()
