"""make_mshab_gym_env once every prerequisite is there: which files it reads, what gym.make gets.

MS-HAB itself is not installable here (not on PyPI, gigabytes of assets), so its packages are
stand-in modules and its files are small placeholders at the paths MS-HAB's README documents."""

from __future__ import annotations

import json
import sys
import types
from pathlib import Path
from typing import Any

import gymnasium
import mani_skill
import pytest
from mani_skill.utils import assets

from mopa_rl.envs import MissingAssetsError, make_mshab_gym_env

REARRANGE = Path("scene_datasets/replica_cad_dataset/rearrange")


@pytest.fixture
def fake_mshab(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> dict[str, Any]:
    """MS-HAB's packages as stand-ins, ManiSkill's asset folder in ``tmp_path`` with a file in
    each asset MS-HAB needs; returns what the stand-ins saw (plan files read, gym.make calls)."""
    seen: dict[str, Any] = {"plans_read": [], "made": []}
    monkeypatch.setattr(mani_skill, "ASSET_DIR", tmp_path)
    for source in ("ReplicaCAD", "ReplicaCADRearrange", "ycb"):
        src = assets.DATA_SOURCES[source]
        monkeypatch.setattr(src, "output_dir", tmp_path)
        (tmp_path / src.target_path).mkdir(parents=True, exist_ok=True)
        (tmp_path / src.target_path / f"{source}.bin").write_bytes(b"x")

    def plan_data_from_file(path: Path) -> types.SimpleNamespace:
        seen["plans_read"].append(Path(path))
        return types.SimpleNamespace(plans=json.loads(Path(path).read_text()), dataset="RCAD")

    planner = types.ModuleType("mshab.envs.planner")
    planner.plan_data_from_file = plan_data_from_file
    envs = types.ModuleType("mshab.envs")
    envs.planner = planner
    mshab = types.ModuleType("mshab")
    mshab.envs = envs
    for name, module in {
        "mshab": mshab,
        "mshab.envs": envs,
        "mshab.envs.planner": planner,
        "shortuuid": types.ModuleType("shortuuid"),
        "dacite": types.ModuleType("dacite"),
    }.items():
        monkeypatch.setitem(sys.modules, name, module)

    def make(env_id: str, **kwargs: Any) -> str:
        seen["made"].append((env_id, kwargs))
        return f"env:{env_id}"

    monkeypatch.setattr(gymnasium, "make", make)
    seen["root"] = tmp_path
    return seen


def _write(path: Path, text: str = "x") -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


def test_subtask_env_gets_its_task_plans_spawn_data_and_fetch(fake_mshab: dict) -> None:
    root = fake_mshab["root"]
    plan = _write(
        root / REARRANGE / "task_plans/tidy_house/pick/val/013_apple.json", '["plan-a", "plan-b"]'
    )
    spawn = _write(root / REARRANGE / "spawn_data/tidy_house/pick/val/spawn_data.pt")
    env = make_mshab_gym_env(
        "PickSubtaskTrain-v0", task="tidy_house", split="val", target="013_apple", obs_mode="rgbd"
    )
    assert env == "env:PickSubtaskTrain-v0"
    assert fake_mshab["plans_read"] == [plan]
    ((env_id, kwargs),) = fake_mshab["made"]
    assert env_id == "PickSubtaskTrain-v0"
    assert kwargs == {
        "task_plans": ["plan-a", "plan-b"],
        "scene_builder_cls": "RCAD",
        "robot_uids": "fetch",
        "max_episode_steps": 200,
        "obs_mode": "rgbd",
        "spawn_data_fp": spawn,
    }


def test_sequential_task_needs_no_spawn_data_and_gym_kwargs_override(fake_mshab: dict) -> None:
    root = fake_mshab["root"]
    plan = _write(root / REARRANGE / "task_plans/set_table/sequential/train/all.json", "[]")
    make_mshab_gym_env("SequentialTask-v0", max_episode_steps=1000)
    assert fake_mshab["plans_read"] == [plan]
    ((_, kwargs),) = fake_mshab["made"]
    assert "spawn_data_fp" not in kwargs and kwargs["max_episode_steps"] == 1000


def test_a_missing_spawn_data_file_is_reported_before_gym_make(fake_mshab: dict) -> None:
    _write(fake_mshab["root"] / REARRANGE / "task_plans/set_table/place/train/all.json", "[]")
    with pytest.raises(MissingAssetsError, match=r"spawn data file .*place/train/spawn_data\.pt"):
        make_mshab_gym_env("PlaceSubtaskTrain-v0")
    assert fake_mshab["made"] == [] and fake_mshab["plans_read"] == []
