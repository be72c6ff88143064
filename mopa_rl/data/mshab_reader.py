"""Reader for the MS-HAB / ManiSkill trajectory format (``<name>.h5`` + ``<name>.json``).

Layout (docs/formats.md section 2): one ``traj_<episode_id>`` group per episode with ``T + 1``
observations (``obs/agent/{qpos,qvel}``, ``obs/extra/...``, ``obs/sensor_data/<cam>/rgb``) and
``T`` actions and flags (``actions``, ``terminated``, ``truncated``, ``success``, ``fail``); the json
holds ``env_info`` and ``episodes[]``. The reader streams: opening a file reads only h5 metadata
(shapes, dtypes) and validates every trajectory against the json; :meth:`MSHABReader.read` then
loads one episode at a time. A 10 GB file never sits in RAM.

``success`` and ``fail`` are optional (ManiSkill writes them only when the env reports them) and read
as all-False when absent; every other dataset is required.
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import h5py
import numpy as np
import torch

from mopa_rl.data.errors import DemoFormatError, HeldActionWarning
from mopa_rl.data.schema import StateBlock, StateLayout, mshab_state_layout
from mopa_rl.data.skills import instruction_from_skill, skill_name
from mopa_rl.embodiment import FETCH, Embodiment

__all__ = ["Episode", "MSHABReader", "TrajectoryInfo"]

_FLAGS = ("terminated", "truncated", "success", "fail")
_OPTIONAL_FLAGS = ("success", "fail")
_FLOAT = "f"
_FLAG_KINDS = "biu"


@dataclass(frozen=True)
class TrajectoryInfo:
    """What the scan learnt about one trajectory without reading its data."""

    traj: str
    episode_id: int
    length: int  # T, the number of actions
    record: dict[str, Any]  # the json episode entry


@dataclass
class Episode:
    """One trajectory of ``T`` steps, as numpy arrays.

    Attributes:
        images: camera -> RGB ``uint8 (T + 1, H, W, 3)``.
        state: ``float32 (T + 1, D_s)`` composed in the reader's
            :class:`~mopa_rl.data.schema.StateLayout` order (MS-HAB: 42-D).
        robot_action: the recorded native actions ``float32 (T, A)`` (Fetch: 13).
        action: the whole-body actions ``float32 (T, D_a)`` (Fetch: 11; held entries dropped).
        terminated, truncated, success, fail: ``bool (T,)``.
        head_deviation: the largest ``|a - fill|`` over held entries (Fetch's head) in the episode.
    """

    source: Path
    traj: str
    episode_id: int
    episode_seed: int | None
    instruction: str
    images: dict[str, np.ndarray]
    state: np.ndarray
    robot_action: np.ndarray
    action: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    success: np.ndarray
    fail: np.ndarray
    head_deviation: float
    record: dict[str, Any] = field(default_factory=dict)

    @property
    def length(self) -> int:
        """T, the number of actions (observations have T + 1 frames)."""
        return int(self.action.shape[0])


def _load_json(path: Path) -> dict[str, Any]:
    if not path.is_file():
        raise DemoFormatError(path, "missing json sidecar (expected next to the .h5 file)")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as err:
        raise DemoFormatError(path, f"not valid json: {err}") from err
    if not isinstance(data, dict) or not isinstance(data.get("episodes"), list):
        raise DemoFormatError(path, "expected an object with an 'episodes' list", key="episodes")
    return data


def _open_h5(path: Path) -> h5py.File:
    if not path.is_file():
        raise DemoFormatError(path, "no such file")
    if path.stat().st_size == 0:
        raise DemoFormatError(path, "empty file (0 bytes)")
    try:
        return h5py.File(path, "r")
    except OSError as err:
        raise DemoFormatError(
            path, f"cannot open as HDF5 (truncated or corrupted?): {err}"
        ) from err


class MSHABReader:
    """Streams the episodes of one MS-HAB trajectory file.

    Args:
        path: the ``.h5`` file; its json sidecar is the same path with ``.json``.
        cameras: cameras to read (default: the embodiment's).
        embodiment: maps 13-D native actions to the whole-body action and names virtual joints.
        state_layout: the datasets that make the state (default: MS-HAB's 42-D layout;
            :func:`mopa_rl.data.source_layout.resolve_source_layout` derives one from a file).
        held_tolerance: largest ``|held entry|`` (Fetch's head) accepted silently.
        warn_held: warn (:class:`HeldActionWarning`) per trajectory whose held entries exceed it.

    Raises:
        DemoFormatError: naming the file, trajectory and key, for any layout problem found by the
            metadata scan at construction, or by :meth:`read` in the data (NaN/inf, corrupt chunks).
    """

    def __init__(
        self,
        path: str | Path,
        *,
        cameras: Sequence[str] | None = None,
        embodiment: Embodiment = FETCH,
        held_tolerance: float = 1e-4,
        warn_held: bool = True,
        state_layout: StateLayout | None = None,
    ) -> None:
        self.path = Path(path)
        self.state_layout = state_layout or mshab_state_layout(len(embodiment.virtual_joints))
        self.json_path = self.path.with_suffix(".json")
        self.cameras = tuple(cameras if cameras is not None else embodiment.cameras)
        self.embodiment = embodiment
        self.held_tolerance = held_tolerance
        self.warn_held = warn_held
        self.skill = skill_name(self.path)
        self.meta = _load_json(self.json_path)
        self._h5 = _open_h5(self.path)
        self.image_hw: tuple[int, int] | None = None
        try:
            self.trajectories = self._scan()
        except BaseException:
            self._h5.close()
            raise

    # -- context ----------------------------------------------------------------------------
    def close(self) -> None:
        self._h5.close()

    def __enter__(self) -> MSHABReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def env_info(self) -> dict[str, Any]:
        return self.meta.get("env_info") or {}

    def __len__(self) -> int:
        return len(self.trajectories)

    def __iter__(self) -> Iterator[Episode]:
        for i in range(len(self)):
            yield self.read(i)

    @property
    def num_frames(self) -> int:
        """Total number of actions (stored rows) over all trajectories."""
        return sum(t.length for t in self.trajectories)

    # -- scan (metadata only) -----------------------------------------------------------------
    def _error(
        self, problem: str, traj: str | None = None, key: str | None = None
    ) -> DemoFormatError:
        return DemoFormatError(self.path, problem, traj=traj, key=key)

    def _scan(self) -> list[TrajectoryInfo]:
        records = self.meta["episodes"]
        in_h5 = {k for k in self._h5 if k.startswith("traj_")}
        if not records and not in_h5:
            raise self._error("no trajectories (empty file: no traj_<i> groups, no json episodes)")
        by_name: dict[str, dict[str, Any]] = {}
        for i, rec in enumerate(records):
            if not isinstance(rec, dict) or not isinstance(rec.get("episode_id"), int):
                raise DemoFormatError(
                    self.json_path, "needs an integer episode_id", key=f"episodes[{i}]"
                )
            name = f"traj_{rec['episode_id']}"
            if name in by_name:
                raise DemoFormatError(
                    self.json_path, "duplicate episode_id", traj=name, key="episode_id"
                )
            by_name[name] = rec
        missing = [n for n in by_name if n not in in_h5]
        if missing:
            raise self._error(
                f"listed in {self.json_path.name} but absent from the h5", traj=missing[0]
            )
        extra = sorted(in_h5 - set(by_name))
        if extra:
            raise self._error(f"present in the h5 but not in {self.json_path.name}", traj=extra[0])
        return [self._scan_traj(name, rec) for name, rec in by_name.items()]

    def _dataset(self, traj: str, key: str, *, required: bool = True) -> h5py.Dataset | None:
        obj = self._h5[traj].get(key)
        if obj is None:
            if required:
                raise self._error("missing dataset", traj, key)
            return None
        if not isinstance(obj, h5py.Dataset):
            raise self._error(f"expected a dataset, found {type(obj).__name__}", traj, key)
        return obj

    def _check(self, traj: str, key: str, ds: h5py.Dataset, shape: tuple, kinds: str) -> None:
        """``shape`` entries of ``None`` match any size."""
        ok = len(ds.shape) == len(shape) and all(
            s is None or s == d for s, d in zip(shape, ds.shape, strict=True)
        )
        if not ok:
            dims = ", ".join("*" if s is None else str(s) for s in shape)
            want = f"({dims},)" if len(shape) == 1 else f"({dims})"
            raise self._error(f"expected shape {want}, got {ds.shape}", traj, key)
        if ds.dtype.kind not in kinds:
            raise self._error(f"expected dtype kind in {kinds!r}, got {ds.dtype}", traj, key)

    def _scan_traj(self, traj: str, rec: dict[str, Any]) -> TrajectoryInfo:
        if not isinstance(self._h5[traj], h5py.Group):
            raise self._error("expected a group", traj)
        if self._h5[traj].get("actions") is None:
            raise self._error(
                "no recorded actions: a demo buffer needs the actions (T, A) the policy learns",
                traj,
                "actions",
            )
        actions = self._dataset(traj, "actions")
        emb = self.embodiment
        if actions.ndim != 2 or actions.shape[1] != emb.robot_action_dim:
            raise self._error(
                f"expected shape (T, {emb.robot_action_dim}) for embodiment {emb.name!r} "
                f"(control mode {emb.control_mode!r}), got {actions.shape}",
                traj,
                "actions",
            )
        self._check(traj, "actions", actions, (None, emb.robot_action_dim), _FLOAT)
        t = actions.shape[0]
        if t < 1:
            raise self._error("no actions (T = 0)", traj, "actions")
        steps = rec.get("elapsed_steps")
        if steps is not None and steps != t:
            raise DemoFormatError(
                self.json_path,
                f"elapsed_steps={steps} but the h5 has {t} actions",
                traj=traj,
                key="elapsed_steps",
            )
        for block in self.state_layout.blocks:
            self._scan_state_block(traj, block, t)
        for cam in self.cameras:
            self._scan_camera(traj, cam, t)
        for flag in _FLAGS:
            ds = self._dataset(traj, flag, required=flag not in _OPTIONAL_FLAGS)
            if ds is not None:
                self._check(traj, flag, ds, (t,), _FLAG_KINDS)
        return TrajectoryInfo(traj, rec["episode_id"], t, rec)

    def _scan_state_block(self, traj: str, block: StateBlock, t: int) -> None:
        ds = self._dataset(traj, block.key)
        width = int(np.prod(ds.shape[1:], dtype=np.int64)) if ds.ndim > 1 else 1
        if ds.ndim < 1 or ds.shape[0] != t + 1 or width not in block.stored_widths:
            widths = " or ".join(str(w) for w in block.stored_widths)
            raise self._error(
                f"expected {t + 1} (T + 1) frames of {widths} values, got shape {ds.shape}",
                traj,
                block.key,
            )
        if ds.dtype.kind not in _FLOAT + _FLAG_KINDS:
            raise self._error(f"expected a numeric dtype, got {ds.dtype}", traj, block.key)

    def _scan_camera(self, traj: str, cam: str, t: int) -> None:
        key = f"obs/sensor_data/{cam}/rgb"
        ds = self._dataset(traj, key)
        self._check(traj, key, ds, (t + 1, None, None, 3), "u")
        if ds.dtype != np.uint8:
            raise self._error(f"expected uint8 RGB, got {ds.dtype}", traj, key)
        hw = (int(ds.shape[1]), int(ds.shape[2]))
        if self.image_hw is None:
            self.image_hw = hw
        elif hw != self.image_hw:
            raise self._error(
                f"image size {hw} differs from the file's first image {self.image_hw}", traj, key
            )

    # -- data -------------------------------------------------------------------------------
    def _read(self, traj: str, key: str) -> np.ndarray:
        try:
            return self._h5[traj][key][()]
        except (OSError, ValueError, RuntimeError) as err:
            raise self._error(f"cannot read (corrupted data?): {err}", traj, key) from err

    def _check_finite(self, traj: str, arr: np.ndarray, keys: Sequence[tuple[str, int]]) -> None:
        """Raise on the first NaN/inf, naming the dataset (``keys``: the column blocks of ``arr``)."""
        bad = ~np.isfinite(arr)
        if not bad.any():
            return
        row, col = (int(v) for v in np.argwhere(bad)[0])
        value = arr[row, col]
        offsets = np.cumsum([0] + [dim for _, dim in keys])
        block = int(np.searchsorted(offsets, col, side="right")) - 1
        key = keys[block][0]
        raise self._error(
            f"non-finite value {value} at step {row}, entry {col - offsets[block]}", traj, key
        )

    def _read_state(self, traj: str) -> np.ndarray:
        blocks = []
        for block in self.state_layout.blocks:
            arr = self._read(traj, block.key).astype(np.float32, copy=False)
            arr = arr.reshape(arr.shape[0], -1)
            if arr.shape[1] == block.dim + block.virtual and block.virtual:
                # ManiSkill lists a mobile base's virtual joints (Fetch: x, y, yaw) first; the state
                # omits them (a real robot does not report them).
                arr = arr[:, block.virtual :]
            blocks.append(arr)
        state = np.concatenate(blocks, axis=1)
        self._check_finite(traj, state, [(b.key, b.dim) for b in self.state_layout.blocks])
        return state

    def _read_flag(self, traj: str, flag: str, t: int) -> np.ndarray:
        if flag in _OPTIONAL_FLAGS and self._h5[traj].get(flag) is None:
            return np.zeros(t, dtype=bool)
        return self._read(traj, flag).astype(bool)

    def _instruction(self, info: TrajectoryInfo) -> str:
        text = info.record.get("instruction", self.env_info.get("instruction"))
        if text is None:
            return instruction_from_skill(self.skill)
        if not isinstance(text, str) or not text.strip():
            raise DemoFormatError(
                self.json_path,
                f"expected a non-empty string, got {text!r}",
                traj=info.traj,
                key="instruction",
            )
        return text

    def _read_images(self, traj: str, out: dict[str, np.ndarray] | None) -> dict[str, np.ndarray]:
        if out is None:
            return {c: self._read(traj, f"obs/sensor_data/{c}/rgb") for c in self.cameras}
        for c in self.cameras:
            key = f"obs/sensor_data/{c}/rgb"
            try:
                self._h5[traj][key].read_direct(out[c])
            except (OSError, ValueError, RuntimeError, TypeError) as err:
                raise self._error(f"cannot read (corrupted data?): {err}", traj, key) from err
        return out

    def read(
        self, index: int, *, images: bool = True, out: dict[str, np.ndarray] | None = None
    ) -> Episode:
        """Load trajectory ``index`` (position in json order).

        ``images=False`` skips the cameras; ``out`` (camera -> C-contiguous ``uint8 (T + 1, H, W, 3)``)
        makes the images decode straight into the caller's buffers.
        """
        info = self.trajectories[index]
        traj, t = info.traj, info.length
        robot_action = self._read(traj, "actions").astype(np.float32, copy=False)
        self._check_finite(traj, robot_action, [("actions", robot_action.shape[1])])
        native = torch.from_numpy(robot_action)
        deviation = float(self.embodiment.held_deviation(native).max())
        if deviation > self.held_tolerance and self.warn_held:
            warnings.warn(
                f"{self.path}: {traj}/actions: held entries {list(self.embodiment.held_indices)} reach "
                f"|a| = {deviation:.4g} (> {self.held_tolerance}); they are dropped from the whole-body action",
                HeldActionWarning,
                stacklevel=2,
            )
        return Episode(
            source=self.path,
            traj=traj,
            episode_id=info.episode_id,
            episode_seed=info.record.get("episode_seed"),
            instruction=self._instruction(info),
            images=self._read_images(traj, out) if images else {},
            state=self._read_state(traj),
            robot_action=robot_action,
            action=self.embodiment.from_robot_action(native).numpy(),
            **{flag: self._read_flag(traj, flag, t) for flag in _FLAGS},
            head_deviation=deviation,
            record=info.record,
        )
