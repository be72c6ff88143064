"""make_env: backends, unknown ids, missing assets / packages / Vulkan, embodiment checks."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from mopa_rl.embodiment import FETCH, Embodiment
from mopa_rl.envs import MissingAssetsError, list_env_ids, make_env, resolve_backends
from mopa_rl.envs.assets import asset_root

ROOT = Path(__file__).resolve().parents[2]


def test_asset_dir_is_inside_the_project() -> None:
    assert Path(os.environ["MS_ASSET_DIR"]).resolve() == (ROOT / ".maniskill").resolve()
    assert asset_root().resolve() == (ROOT / ".maniskill" / "data").resolve()


def test_known_ids_include_fetch_tasks_and_mshab() -> None:
    ids = list_env_ids()
    assert "PickCube-v1" in ids["maniskill"] and "PushCube-v1" in ids["maniskill"]
    assert "PickSubtaskTrain-v0" in ids["mshab"] and "SequentialTask-v0" in ids["mshab"]
    assert all(i.startswith("MiniHAB-") for i in ids["minihab"])


def test_unknown_id_lists_the_known_ones() -> None:
    with pytest.raises(KeyError, match=r"unknown env id 'PickKube-v1'.*PickCube-v1"):
        make_env("PickKube-v1")


def test_robot_the_task_does_not_support_is_refused() -> None:
    with pytest.raises(ValueError, match="does not support robot 'fetch'"):
        make_env("PegInsertionSide-v1", obs_mode="state")


def test_cpu_backend_refuses_batched_envs() -> None:
    with pytest.raises(ValueError, match="one env per process"):
        resolve_backends("cpu", "cpu", num_envs=4)
    assert resolve_backends("cpu", "auto", 1)[0] == "cpu"
    with pytest.raises(ValueError, match="sim_backend must be"):
        resolve_backends("tpu", "cpu", 1)
    with pytest.raises(ValueError, match="obs_mode must be one of"):
        make_env("PickCube-v1", obs_mode="pointcloud")


def _tree(path: Path) -> list[str]:
    return sorted(str(p.relative_to(path)) for p in path.rglob("*")) if path.exists() else []


def test_env_needing_assets_fails_clearly_without_download_or_empty_folders() -> None:
    before = _tree(asset_root())
    with pytest.raises(
        MissingAssetsError, match=r"(?s)needs assets.*ycb: expected at .*download_asset ycb"
    ):
        make_env("PickSingleYCB-v1", obs_mode="state")
    assert _tree(asset_root()) == before


def test_empty_asset_folder_counts_as_missing(tmp_path: Path) -> None:
    """A folder left empty by a failed download must not pass as an installed asset."""
    from mani_skill.utils import assets

    source = assets.DATA_SOURCES["ycb"]
    folder = Path(source.output_dir) / source.target_path
    assert not folder.exists()
    folder.mkdir(parents=True)
    try:
        with pytest.raises(MissingAssetsError, match="Remove any empty folder"):
            make_env("PickSingleYCB-v1", obs_mode="state")
    finally:
        folder.rmdir()
        for parent in folder.parents:
            if parent == asset_root().parent or any(parent.iterdir()):
                break
            parent.rmdir()


def test_mshab_without_its_package_lists_everything_missing() -> None:
    with pytest.raises(MissingAssetsError) as info:
        make_env(
            "PickSubtaskTrain-v0", obs_mode="state", mshab={"task": "set_table", "split": "val"}
        )
    text = str(info.value)
    for fragment in (
        "python package 'mshab'",
        "ManiSkill asset 'ReplicaCAD'",
        "ManiSkill asset 'ycb'",
        "task_plans/set_table/pick/val/all.json",
        "spawn_data/set_table/pick/val/spawn_data.pt",
        "git clone https://github.com/arth-shukla/mshab",
    ):
        assert fragment in text, fragment
    with pytest.raises(ValueError, match="MS-HAB task must be one of"):
        make_env("PickSubtaskTrain-v0", mshab={"task": "kitchen"})


@pytest.mark.sim
def test_embodiment_that_does_not_match_the_controller_is_refused() -> None:
    names = list(FETCH.robot_action_names)
    names[8], names[10] = names[10], names[8]  # claim the torso comes before the head
    wrong = Embodiment.from_dict({**FETCH.to_dict(), "name": "fetch", "robot_action_names": names})
    with pytest.raises(ValueError, match="controller's action entries are"):
        make_env("PickCube-v1", obs_mode="state", embodiment=wrong)


@pytest.mark.sim
def test_unknown_camera_is_refused() -> None:
    with pytest.raises(
        ValueError,
        match=r"no camera\(s\) \['wrist'\]; available: \['base_camera', 'fetch_hand', 'fetch_head'\]",
    ):
        make_env("PickCube-v1", obs_mode="rgb", cameras=["fetch_head", "wrist"])


@pytest.mark.sim
def test_missing_vulkan_driver_points_at_make_setup(tmp_path: Path) -> None:
    code = (
        "from mopa_rl.envs import make_env, VulkanUnavailableError\n"
        "try:\n    make_env('PickCube-v1', obs_mode='state')\n"
        "except VulkanUnavailableError as e:\n    print('CAUGHT', e)\n"
    )
    env = {
        **os.environ,
        "VK_ICD_FILENAMES": str(tmp_path / "no_driver.json"),
        "VK_DRIVER_FILES": str(tmp_path / "no_driver.json"),
    }
    out = subprocess.run(
        [sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120
    )
    assert "CAUGHT" in out.stdout, out.stdout + out.stderr
    assert "make setup" in out.stdout and "Vulkan" in out.stdout
