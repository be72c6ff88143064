"""What a ManiSkill trajectory file holds, read from its own metadata: the embodiment that reads its
actions, the datasets that make its state, and its cameras (docs/formats.md section 4).

- **Embodiment** (``embodiment="auto"``): ``env_info.env_kwargs.robot_uids`` and the episodes'
  ``control_mode`` pick one through :data:`mopa_rl.embodiment.CONTROLLER_EMBODIMENTS`.
- **State** (``state_layout="auto"``): MS-HAB's 42-D layout when the file has its keys; else a flat
  ``obs`` dataset (``obs_mode="state"``) as it is; else every leaf of ``obs/agent`` then ``obs/extra``
  (``state_dict``, ``rgb``, ``rgbd``), flattened per frame, the base's virtual joints dropped.
- A file without observations (``obs_mode="none"``) has no state for the policy: the error says
  how to replay it with observations (ManiSkill's ``replay_trajectory`` re-creates them from the
  recorded ``env_states``).

Only the json and the first trajectory's h5 metadata are read; the reader then checks every
trajectory against the resolved layout. All files of one buffer must resolve to the same layout.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import h5py

from mopa_rl.data.errors import DemoFormatError
from mopa_rl.data.mshab_reader import _load_json, _open_h5
from mopa_rl.data.schema import STATE_FIELDS, StateBlock, StateLayout, mshab_state_layout
from mopa_rl.embodiment import Embodiment, embodiment_for_controller, get_embodiment

__all__ = ["SourceLayout", "file_embodiment", "resolve_source_layout"]

#: Groups of a dict observation that hold the state, in this order; ``sensor_*`` hold cameras.
_STATE_GROUPS = ("agent", "extra")


@dataclass(frozen=True)
class SourceLayout:
    """The resolved layout of a set of trajectory files.

    Attributes:
        embodiment: reads the native actions ``(T, A)`` into whole-body ones.
        state: the datasets of the state ``(T + 1, state.dim)``.
        cameras: cameras with ``rgb`` in the first file (sorted), whether or not they are stored.
    """

    embodiment: Embodiment
    state: StateLayout
    cameras: tuple[str, ...]


def _robot(json_path: Path, env_info: Mapping[str, Any]) -> str:
    key = "env_info.env_kwargs.robot_uids"
    robot = (env_info.get("env_kwargs") or {}).get("robot_uids")
    if isinstance(robot, list | tuple) and len(robot) == 1:
        robot = robot[0]
    if robot is None:
        raise DemoFormatError(
            json_path, "no robot recorded: pass embodiment=<registered name> instead", key=key
        )
    if not isinstance(robot, str):
        raise DemoFormatError(
            json_path, f"expected one robot uid, got {robot!r} (multi-agent files)", key=key
        )
    return robot


def _control_mode(json_path: Path, meta: Mapping[str, Any]) -> str:
    default = (meta.get("env_info", {}).get("env_kwargs") or {}).get("control_mode")
    modes = {e.get("control_mode", default) for e in meta["episodes"]} or {default}
    if None in modes:
        raise DemoFormatError(
            json_path, "no control_mode recorded (needed to read the actions)", key="control_mode"
        )
    if len(modes) > 1:
        raise DemoFormatError(
            json_path, f"episodes use several control modes {sorted(modes)}", key="control_mode"
        )
    return modes.pop()


def file_embodiment(path: Path) -> Embodiment:
    """The embodiment a file's ``env_info`` and ``control_mode`` name (``DemoFormatError`` if none)."""
    json_path = path.with_suffix(".json")
    meta = _load_json(json_path)
    robot, mode = _robot(json_path, meta.get("env_info") or {}), _control_mode(json_path, meta)
    try:
        return embodiment_for_controller(robot, mode)
    except KeyError as err:
        raise DemoFormatError(json_path, err.args[0], key="control_mode") from None


def _leaves(group: h5py.Group, prefix: str) -> list[tuple[str, h5py.Dataset]]:
    """Datasets below ``group`` in the file's order, with their keys relative to the trajectory."""
    out: list[tuple[str, h5py.Dataset]] = []
    for name, obj in group.items():
        key = f"{prefix}/{name}"
        out.extend(_leaves(obj, key) if isinstance(obj, h5py.Group) else [(key, obj)])
    return out


def _generic_state(obs: h5py.Group, embodiment: Embodiment) -> StateLayout:
    virtual = len(embodiment.virtual_joints)
    blocks = []
    for group in _STATE_GROUPS:
        if isinstance(obs.get(group), h5py.Group):
            for key, ds in _leaves(obs[group], f"obs/{group}"):
                width = 1
                for d in ds.shape[1:]:
                    width *= int(d)
                joints = key in ("obs/agent/qpos", "obs/agent/qvel") and width > virtual
                v = virtual if joints else 0
                blocks.append(StateBlock(key, width - v, v))
    return StateLayout("generic", tuple(blocks))


def _state_layout(path: Path, h5: h5py.File, traj: str, embodiment: Embodiment) -> StateLayout:
    obs = h5[traj].get("obs")
    if obs is None or (isinstance(obs, h5py.Group) and not _leaves(obs, "obs")):
        raise DemoFormatError(
            path,
            "no observations (recorded with obs_mode='none'?): a demo buffer needs a state. "
            "Replay the file with observations first: python -m "
            f"mani_skill.trajectory.replay_trajectory --traj-path {path} -o state_dict "
            "--use-env-states --save-traj --allow-failure (writes <name>.state_dict.<control_mode>.<backend>.h5)",
            traj=traj,
            key="obs",
        )
    if isinstance(obs, h5py.Dataset):
        if obs.ndim != 2:
            raise DemoFormatError(
                path, f"expected a flat state (T + 1, D), got {obs.shape}", traj=traj, key="obs"
            )
        return StateLayout("flat", (StateBlock("obs", int(obs.shape[1])),))
    if all(f"{f.group}/{f.name}" in obs for f in STATE_FIELDS):
        return mshab_state_layout(len(embodiment.virtual_joints))
    layout = _generic_state(obs, embodiment)
    if not layout.blocks:
        raise DemoFormatError(
            path,
            f"no state datasets under obs/{' or obs/'.join(_STATE_GROUPS)} (found {sorted(obs)})",
            traj=traj,
            key="obs",
        )
    return layout


def _cameras(h5: h5py.File, traj: str) -> tuple[str, ...]:
    sensors = h5[traj].get("obs/sensor_data")
    if not isinstance(sensors, h5py.Group):
        return ()
    return tuple(sorted(c for c in sensors if "rgb" in sensors[c]))


def _inspect(path: Path, embodiment: Embodiment) -> tuple[StateLayout, tuple[str, ...]]:
    with _open_h5(path) as h5:
        trajs = [k for k in h5 if k.startswith("traj_")]
        if not trajs:
            raise DemoFormatError(path, "no trajectories (no traj_<i> groups)")
        return _state_layout(path, h5, trajs[0], embodiment), _cameras(h5, trajs[0])


def resolve_source_layout(
    sources: Sequence[Path],
    embodiment: str | Embodiment | Mapping[str, Any] = "auto",
    state_layout: str | StateLayout = "auto",
) -> SourceLayout:
    """The layout shared by every file of ``sources``.

    Args:
        embodiment: ``"auto"`` (from each file's ``env_info`` and ``control_mode``), a registry
            name, a mapping of Embodiment fields or an instance.
        state_layout: ``"auto"``, ``"mshab"`` (MS-HAB's 42-D state) or a :class:`StateLayout`.

    Raises:
        DemoFormatError: naming the file and key, when a file cannot be used or differs from the
            first one.
    """
    if not sources:
        raise ValueError("no trajectory files given")
    first: SourceLayout | None = None
    for path in sources:
        emb = file_embodiment(path) if embodiment == "auto" else get_embodiment(embodiment)
        state, cameras = _inspect(path, emb)
        if isinstance(state_layout, StateLayout):
            state = state_layout
        elif state_layout == "mshab":
            state = mshab_state_layout(len(emb.virtual_joints))
        elif state_layout != "auto":
            raise ValueError(
                f"state_layout must be 'auto', 'mshab' or a StateLayout, got {state_layout!r}"
            )
        layout = SourceLayout(emb, state, cameras)
        if first is None:
            first = layout
            continue
        for what, mine, theirs in (
            ("embodiment", emb.name, first.embodiment.name),
            ("state layout", state.to_dict(), first.state.to_dict()),
        ):
            if mine != theirs:
                raise DemoFormatError(
                    path, f"{what} {mine} differs from {sources[0]}'s {theirs}; convert them apart"
                )
    assert first is not None
    return first
