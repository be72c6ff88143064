"""Reader and writer of the MS-HAB / ManiSkill trajectory format, checked against raw arrays."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from mopa_rl.data import HeldActionWarning, MSHABReader, MSHABTrajectoryWriter
from mopa_rl.data.synthetic import SYNTHETIC_ENV_INFO, synthetic_episode
from mopa_rl.embodiment import FETCH

REPO = Path(__file__).resolve().parents[2]
IMAGE_HW = (16, 16)


def expected_state(obs: dict, drop: int = 0) -> np.ndarray:
    """The documented 42-D order, built independently of the reader."""
    agent, extra = obs["agent"], obs["extra"]
    return np.concatenate(
        [
            agent["qpos"][:, drop:],
            agent["qvel"][:, drop:],
            extra["tcp_pose_wrt_base"],
            extra["obj_pose_wrt_base"],
            extra["goal_pos_wrt_base"],
            extra["is_grasped"][:, None].astype(np.float32),
        ],
        axis=1,
    )


def test_reader_returns_every_field_of_the_written_episodes(tmp_path: Path, make_file) -> None:
    path = tmp_path / "pick" / "013_apple.h5"
    raw = make_file(path, [5, 7, 3], seed=3)
    with MSHABReader(path) as reader:
        assert [t.length for t in reader.trajectories] == [5, 7, 3]
        assert reader.num_frames == 15 and reader.image_hw == IMAGE_HW
        assert reader.env_info == SYNTHETIC_ENV_INFO
        for i, (ep, src) in enumerate(zip(reader, raw, strict=True)):
            t = src["actions"].shape[0]
            assert ep.traj == f"traj_{i}" and ep.episode_id == i and ep.episode_seed == 3000 + i
            assert ep.length == t
            for cam in FETCH.cameras:
                np.testing.assert_array_equal(ep.images[cam], src["obs"]["sensor_data"][cam]["rgb"])
                assert ep.images[cam].shape == (t + 1, *IMAGE_HW, 3)
            np.testing.assert_array_equal(ep.state, expected_state(src["obs"]))
            assert ep.state.shape == (t + 1, 42) and ep.state.dtype == np.float32
            np.testing.assert_array_equal(ep.robot_action, src["actions"])
            # whole-body = [arm 7, gripper | torso, base 2]: native indices 0..7, 10, 11, 12
            np.testing.assert_array_equal(
                ep.action, src["actions"][:, [0, 1, 2, 3, 4, 5, 6, 7, 10, 11, 12]]
            )
            for flag in ("terminated", "truncated", "success", "fail"):
                np.testing.assert_array_equal(getattr(ep, flag), src[flag])
            assert ep.instruction == "pick up the apple"  # derived from pick/013_apple
            assert ep.head_deviation == 0.0


def test_virtual_base_joints_are_dropped(tmp_path: Path, make_file) -> None:
    path = tmp_path / "x.h5"
    raw = make_file(path, [4], virtual_joints=True)
    assert raw[0]["obs"]["agent"]["qpos"].shape == (5, 15)
    with MSHABReader(path) as reader:
        np.testing.assert_array_equal(reader.read(0).state, expected_state(raw[0]["obs"], drop=3))


def test_instruction_precedence_episode_then_env_info_then_skill(tmp_path: Path, make_file) -> None:
    path = tmp_path / "open" / "fridge.h5"
    rng = np.random.default_rng(0)
    env_info = {**SYNTHETIC_ENV_INFO, "instruction": "open the tall fridge"}
    with MSHABTrajectoryWriter(path, env_info) as writer:
        writer.add_episode(
            **synthetic_episode(rng, 3, image_hw=IMAGE_HW), episode_seed=0, instruction="open it"
        )
        writer.add_episode(**synthetic_episode(rng, 3, image_hw=IMAGE_HW), episode_seed=1)
    with MSHABReader(path) as reader:
        assert [ep.instruction for ep in reader] == ["open it", "open the tall fridge"]
    make_file(path, [3])
    with MSHABReader(path) as reader:
        assert reader.read(0).instruction == "open the fridge"


def test_nonzero_head_actions_warn_with_file_and_trajectory(tmp_path: Path, make_file) -> None:
    path = tmp_path / "h.h5"
    make_file(path, [3, 3], head_action=0.25)
    with (
        MSHABReader(path) as reader,
        pytest.warns(HeldActionWarning, match=r"h\.h5: traj_1/actions.*0\.25"),
    ):
        ep = reader.read(1)
    assert ep.head_deviation == pytest.approx(0.25)
    assert ep.action.shape == (3, 11)


def test_writer_layout_is_maniskills(tmp_path: Path, make_file) -> None:
    path = tmp_path / "w.h5"
    make_file(path, [4, 2])
    data = json.loads(path.with_suffix(".json").read_text())
    assert data["env_info"] == SYNTHETIC_ENV_INFO
    rec = data["episodes"][1]
    assert {k: rec[k] for k in ("episode_id", "episode_seed", "control_mode", "elapsed_steps")} == {
        "episode_id": 1,
        "episode_seed": 1,
        "control_mode": "pd_joint_delta_pos",
        "elapsed_steps": 2,
    }
    assert rec["reset_kwargs"] == {"seed": 1} and rec["success"] is True and rec["fail"] is False
    with h5py.File(path) as f:
        assert sorted(f) == ["traj_0", "traj_1"]
        g = f["traj_0"]
        assert g["actions"].shape == (4, 13) and g["actions"].dtype == np.float32
        for flag in ("terminated", "truncated", "success", "fail"):
            assert g[flag].shape == (4,) and g[flag].dtype == bool
        rgb = g["obs/sensor_data/fetch_head/rgb"]
        assert rgb.shape == (5, *IMAGE_HW, 3) and rgb.dtype == np.uint8
        assert rgb.compression == "gzip" and rgb.compression_opts == 5
        assert g["obs/agent/qpos"].shape == (5, 12) and g["obs/agent/qpos"].compression is None
    assert not path.with_name("w.parts").exists() and not path.with_name("w.h5.lock").exists()


def test_writer_rejects_inconsistent_episodes_and_writes_nothing(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    path = tmp_path / "bad.h5"
    with MSHABTrajectoryWriter(path, SYNTHETIC_ENV_INFO) as writer:
        ep = synthetic_episode(rng, 3, image_hw=IMAGE_HW)
        ep["obs"]["agent"]["qvel"] = ep["obs"]["agent"]["qvel"][:3]  # T rows instead of T + 1
        with pytest.raises(ValueError, match=r"obs/agent/qvel has shape \(3, 12\), expected 4"):
            writer.add_episode(**ep, episode_seed=0)
        ep = synthetic_episode(rng, 3, image_hw=IMAGE_HW)
        with pytest.raises(ValueError, match=r"success must have shape \(3,\)"):
            writer.add_episode(**{**ep, "success": np.zeros(4, bool)}, episode_seed=0)
        writer.add_episode(**ep, episode_seed=7)
    with MSHABReader(path) as reader:
        assert len(reader) == 1 and reader.trajectories[0].record["episode_seed"] == 7


def test_writer_appends_to_a_finished_file(tmp_path: Path, make_file) -> None:
    path = tmp_path / "a.h5"
    first = make_file(path, [3, 4], seed=1)
    rng = np.random.default_rng(9)
    extra = synthetic_episode(rng, 5, image_hw=IMAGE_HW)
    with MSHABTrajectoryWriter(path) as writer:
        assert [e["episode_id"] for e in writer.episodes] == [0, 1]
        assert writer.add_episode(**extra, episode_seed=99) == 2
        with MSHABReader(path) as before:  # the finished file is untouched until close()
            assert len(before) == 2
    with MSHABReader(path) as reader:
        assert [t.length for t in reader.trajectories] == [3, 4, 5]
        np.testing.assert_array_equal(reader.read(0).robot_action, first[0]["actions"])
        np.testing.assert_array_equal(reader.read(2).robot_action, extra["actions"])


_KILLED_WRITER = """
import os, signal, sys
from pathlib import Path
import numpy as np
from mopa_rl.data.mshab_writer import MSHABTrajectoryWriter
from mopa_rl.data.synthetic import SYNTHETIC_ENV_INFO, synthetic_episode
path, mode = Path(sys.argv[1]), sys.argv[2]
rng = np.random.default_rng(0)
if mode == "merge":
    # die between the h5 rename and the json rename of the final merge
    real = Path.replace
    def replace(self, target):
        if Path(target) == path.with_suffix(".json"):
            os.kill(os.getpid(), signal.SIGKILL)
        return real(self, target)
    Path.replace = replace
writer = MSHABTrajectoryWriter(path, SYNTHETIC_ENV_INFO, commit_every=2)
for i in range(5):
    writer.add_episode(**synthetic_episode(rng, 3, image_hw=(16, 16)), episode_seed=i)
if mode == "merge":
    writer.close()
os.kill(os.getpid(), signal.SIGKILL)  # 5 episodes added, 4 committed in two parts, 1 in the open part
"""


def _run_killed(path: Path, mode: str) -> None:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.run(
        [sys.executable, "-c", textwrap.dedent(_KILLED_WRITER), str(path), mode],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == -signal.SIGKILL, proc.stderr


def test_killed_writer_leaves_no_file_and_resumes(tmp_path: Path) -> None:
    path = tmp_path / "k.h5"
    _run_killed(path, "parts")
    assert not path.exists() and not path.with_suffix(".json").exists()
    rng = np.random.default_rng(1)
    with MSHABTrajectoryWriter(path, SYNTHETIC_ENV_INFO) as writer:
        assert [e["episode_seed"] for e in writer.episodes] == [0, 1, 2, 3]  # the open part is lost
        assert (
            writer.add_episode(**synthetic_episode(rng, 2, image_hw=IMAGE_HW), episode_seed=4) == 4
        )
    with MSHABReader(path) as reader:
        assert [t.length for t in reader.trajectories] == [3, 3, 3, 3, 2]
        assert [ep.episode_seed for ep in reader] == [0, 1, 2, 3, 4]


def test_writer_killed_inside_the_final_merge_is_completed_on_reopen(tmp_path: Path) -> None:
    path = tmp_path / "m.h5"
    _run_killed(path, "merge")
    assert path.exists() and not path.with_suffix(".json").exists()  # h5 renamed, json not yet
    with MSHABTrajectoryWriter(path) as writer:
        assert len(writer.episodes) == 5
    with MSHABReader(path) as reader:
        assert len(reader) == 5


def test_second_writer_on_the_same_file_is_refused(tmp_path: Path) -> None:
    path = tmp_path / "l.h5"
    with (
        MSHABTrajectoryWriter(path, SYNTHETIC_ENV_INFO),
        pytest.raises(RuntimeError, match="another MSHABTrajectoryWriter"),
    ):
        MSHABTrajectoryWriter(path, SYNTHETIC_ENV_INFO)
