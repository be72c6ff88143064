"""Bad demonstration files: every case raises a DemoFormatError naming file, trajectory and key."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import h5py
import numpy as np
import pytest

from mopa_rl.data import DemoFormatError, MSHABReader, make_demo_buffer


def _edit_h5(path: Path, fn: Callable[[h5py.File], None]) -> None:
    with h5py.File(path, "a") as f:
        fn(f)


def _replace(key: str, make: Callable[[np.ndarray], np.ndarray]) -> Callable[[h5py.File], None]:
    def edit(f: h5py.File) -> None:
        old = f["traj_1"][key][()]
        del f["traj_1"][key]
        f["traj_1"].create_dataset(key, data=make(old))

    return edit


def _edit_json(path: Path, fn: Callable[[dict], None]) -> None:
    jp = path.with_suffix(".json")
    data = json.loads(jp.read_text())
    fn(data)
    jp.write_text(json.dumps(data))


def _nan_at(row: int, col: int, value: float) -> Callable[[np.ndarray], np.ndarray]:
    def make(a: np.ndarray) -> np.ndarray:
        a = a.copy()
        a[row, col] = value
        return a

    return make


# (edit of the good file, traj, key, message pattern, raised at open (True) or at read (False))
CASES = {
    "missing dataset": (
        lambda p: _edit_h5(p, lambda f: f["traj_1/obs/agent"].pop("qvel")),
        "traj_1",
        "obs/agent/qvel",
        "missing dataset",
        True,
    ),
    "missing camera": (
        lambda p: _edit_h5(p, lambda f: f["traj_1/obs/sensor_data"].pop("fetch_hand")),
        "traj_1",
        "obs/sensor_data/fetch_hand/rgb",
        "missing dataset",
        True,
    ),
    "qpos width": (
        lambda p: _edit_h5(p, _replace("obs/agent/qpos", lambda a: a[:, :11])),
        "traj_1",
        "obs/agent/qpos",
        r"frames of 12 or 15 values, got shape \(5, 11\)",
        True,
    ),
    "obs rows": (
        lambda p: _edit_h5(p, _replace("obs/extra/tcp_pose_wrt_base", lambda a: a[:-1])),
        "traj_1",
        "obs/extra/tcp_pose_wrt_base",
        r"expected 5 \(T \+ 1\) frames of 7 values",
        True,
    ),
    "action width": (
        lambda p: _edit_h5(p, _replace("actions", lambda a: a[:, :12])),
        "traj_1",
        "actions",
        r"expected shape \(T, 13\) for embodiment 'fetch'",
        True,
    ),
    "rgb dtype": (
        lambda p: _edit_h5(
            p, _replace("obs/sensor_data/fetch_head/rgb", lambda a: a.astype(np.float32))
        ),
        "traj_1",
        "obs/sensor_data/fetch_head/rgb",
        "expected dtype",
        True,
    ),
    "action dtype": (
        lambda p: _edit_h5(p, _replace("actions", lambda a: (a * 10).astype(np.int32))),
        "traj_1",
        "actions",
        "expected dtype",
        True,
    ),
    "flag shape": (
        lambda p: _edit_h5(p, _replace("terminated", lambda a: a[:-1])),
        "traj_1",
        "terminated",
        r"expected shape \(4,\)",
        True,
    ),
    "nan action": (
        lambda p: _edit_h5(p, _replace("actions", _nan_at(2, 5, np.nan))),
        "traj_1",
        "actions",
        "non-finite value nan at step 2, entry 5",
        False,
    ),
    "inf state": (
        lambda p: _edit_h5(p, _replace("obs/extra/goal_pos_wrt_base", _nan_at(3, 1, np.inf))),
        "traj_1",
        "obs/extra/goal_pos_wrt_base",
        "non-finite value inf at step 3, entry 1",
        False,
    ),
    "json lists extra episode": (
        lambda p: _edit_json(
            p, lambda d: d["episodes"].append({**d["episodes"][0], "episode_id": 7})
        ),
        "traj_7",
        None,
        "listed in .*json but absent from the h5",
        True,
    ),
    "h5 has extra trajectory": (
        lambda p: _edit_json(p, lambda d: d["episodes"].pop(1)),
        "traj_1",
        None,
        "present in the h5 but not in",
        True,
    ),
    "elapsed steps": (
        lambda p: _edit_json(p, lambda d: d["episodes"][1].update(elapsed_steps=9)),
        "traj_1",
        "elapsed_steps",
        "elapsed_steps=9 but the h5 has 4 actions",
        True,
    ),
    "bad instruction": (
        lambda p: _edit_json(p, lambda d: d["episodes"][1].update(instruction="")),
        "traj_1",
        "instruction",
        "non-empty string",
        False,
    ),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_file_names_file_trajectory_and_key(tmp_path: Path, make_file, case: str) -> None:
    path = tmp_path / "pick" / "013_apple.h5"
    make_file(path, [3, 4])
    edit, traj, key, pattern, at_open = CASES[case]
    edit(path)
    if at_open:  # the metadata scan rejects the file
        with pytest.raises(DemoFormatError, match=pattern) as info:
            MSHABReader(path)
    else:  # the scan accepts it (a full read would cost every file); reading the rows raises
        with MSHABReader(path) as reader, pytest.raises(DemoFormatError, match=pattern) as info:
            for _ in reader:
                pass
    err = info.value
    assert Path(err.path).name in ("013_apple.h5", "013_apple.json")
    assert (err.traj, err.key) == (traj, key)
    assert str(err).startswith(err.path) and traj in str(err)


def test_truncated_file(tmp_path: Path, make_file) -> None:
    path = tmp_path / "t.h5"
    make_file(path, [3, 4])
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(
        DemoFormatError, match=r"t\.h5: cannot open as HDF5 \(truncated or corrupted\?\)"
    ):
        MSHABReader(path)


def test_corrupted_image_chunk_names_trajectory_and_key(tmp_path: Path, make_file) -> None:
    path = tmp_path / "c.h5"
    make_file(path, [3, 4])
    with h5py.File(path) as f:
        info = f["traj_1/obs/sensor_data/fetch_hand/rgb"].id.get_chunk_info(0)
    with open(path, "r+b") as fh:
        fh.seek(info.byte_offset)
        fh.write(b"\xff" * info.size)
    with MSHABReader(path) as reader:
        reader.read(0)
        with pytest.raises(DemoFormatError, match="cannot read") as err:
            reader.read(1)
    assert (err.value.traj, err.value.key) == ("traj_1", "obs/sensor_data/fetch_hand/rgb")


def test_empty_files(tmp_path: Path, make_file) -> None:
    path = tmp_path / "e.h5"
    path.write_bytes(b"")
    path.with_suffix(".json").write_text(json.dumps({"env_info": {}, "episodes": []}))
    with pytest.raises(DemoFormatError, match=r"e\.h5: empty file \(0 bytes\)"):
        MSHABReader(path)
    h5py.File(path, "w").close()
    with pytest.raises(DemoFormatError, match="no trajectories"):
        MSHABReader(path)


def test_missing_or_invalid_json(tmp_path: Path, make_file) -> None:
    path = tmp_path / "j.h5"
    make_file(path, [3])
    path.with_suffix(".json").write_text("{not json")
    with pytest.raises(DemoFormatError, match=r"j\.json: not valid json"):
        MSHABReader(path)
    path.with_suffix(".json").unlink()
    with pytest.raises(DemoFormatError, match=r"j\.json: missing json sidecar"):
        MSHABReader(path)


def test_bad_file_in_a_suite_fails_the_conversion_and_leaves_no_cache(suite: dict) -> None:
    _edit_h5(suite["files"][1], _replace("actions", _nan_at(0, 0, np.nan)))
    with pytest.raises(DemoFormatError, match=r"024_bowl\.h5: traj_1/actions: non-finite"):
        make_demo_buffer(suite["root"], cache_dir=suite["cache"], progress=False)
    assert [p.name for p in suite["cache"].iterdir() if not p.name.startswith(".")] == []
    assert not list(suite["cache"].glob(".build-*"))
