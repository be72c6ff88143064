"""ManiSkill-HAB (MS-HAB) envs: prerequisite checks and the gym factory.

MS-HAB's code is not on PyPI (``pip install -e`` a clone of https://github.com/arth-shukla/mshab,
plus ``shortuuid`` and ``dacite``) and its envs need ManiSkill's ReplicaCAD, ReplicaCADRearrange and
YCB assets and MS-HAB's task plans and spawn data. Every prerequisite is checked before anything is
built, and the error lists all that is missing; nothing is downloaded or prompted for.

We call ``gym.make`` ourselves instead of ``mshab.envs.make`` and skip MS-HAB's ``RecordEpisode``:
with gymnasium 1.x both break (``VectorEnvWrapper`` was renamed, ``options=None`` on reset).
"""

from __future__ import annotations

import importlib
from pathlib import Path
from typing import Any

from .assets import MissingAssetsError, asset_root

__all__ = ["MSHAB_ENV_IDS", "MSHAB_SUBTASKS", "MSHAB_TASKS", "make_mshab_gym_env", "mshab_paths"]

#: MS-HAB env id -> subtask folder name in the task-plan / spawn-data trees.
MSHAB_SUBTASKS: dict[str, str] = {
    "PickSubtaskTrain-v0": "pick",
    "PlaceSubtaskTrain-v0": "place",
    "OpenSubtaskTrain-v0": "open",
    "CloseSubtaskTrain-v0": "close",
    "NavigateSubtaskTrain-v0": "navigate",
    "SequentialTask-v0": "sequential",
}
MSHAB_ENV_IDS: tuple[str, ...] = tuple(MSHAB_SUBTASKS)
MSHAB_TASKS: tuple[str, ...] = ("set_table", "tidy_house", "prepare_groceries")
_MSHAB_SOURCES = ("ReplicaCAD", "ReplicaCADRearrange", "ycb")
_INSTALL = (
    "Install MS-HAB from a clone (it is not on PyPI): `git clone https://github.com/arth-shukla/mshab "
    "&& pip install -e mshab shortuuid dacite`; get ManiSkill's assets on a machine with network "
    "access: `python -m mani_skill.utils.download_asset ReplicaCAD ReplicaCADRearrange ycb` "
    "(into $MS_ASSET_DIR), and MS-HAB's task plans and spawn data into "
    "$MS_ASSET_DIR/data/scene_datasets/replica_cad_dataset/rearrange/ as MS-HAB's README explains."
)


def mshab_paths(env_id: str, task: str, split: str, target: str = "all") -> dict[str, Path]:
    """The task-plan json and spawn-data file an MS-HAB env needs."""
    subtask = MSHAB_SUBTASKS[env_id]
    rearrange = asset_root() / "scene_datasets" / "replica_cad_dataset" / "rearrange"
    paths = {"task_plan": rearrange / "task_plans" / task / subtask / split / f"{target}.json"}
    if subtask != "sequential":
        paths["spawn_data"] = rearrange / "spawn_data" / task / subtask / split / "spawn_data.pt"
    return paths


def _missing_prerequisites(env_id: str, task: str, split: str, target: str) -> list[str]:
    missing: list[str] = []
    for module in ("mshab", "shortuuid", "dacite"):
        try:
            importlib.import_module(module)
        except ImportError as err:
            missing.append(f"python package {module!r} ({err})")
    from mani_skill.utils import assets

    for source_id in _MSHAB_SOURCES:
        source = assets.DATA_SOURCES.get(source_id)
        if source is None:
            missing.append(f"ManiSkill data source {source_id!r} (unknown to this ManiSkill)")
            continue
        path = Path(source.output_dir) / source.target_path
        if not path.exists() or not any(p.is_file() for p in path.rglob("*")):
            missing.append(f"ManiSkill asset {source_id!r} at {path}")
    for name, path in mshab_paths(env_id, task, split, target).items():
        if not path.is_file():
            missing.append(f"MS-HAB {name.replace('_', ' ')} file {path}")
    return missing


def make_mshab_gym_env(
    env_id: str,
    *,
    task: str = "set_table",
    split: str = "train",
    target: str = "all",
    **gym_kwargs: Any,
) -> Any:
    """``gym.make`` an MS-HAB env after checking every prerequisite.

    Args:
        env_id: one of :data:`MSHAB_ENV_IDS`.
        task: ``"set_table"``, ``"tidy_house"`` or ``"prepare_groceries"``.
        split: ``"train"`` or ``"val"`` task plans (evaluation uses ``"val"``).
        target: task-plan file stem: ``"all"`` or one target, e.g. ``"013_apple"``.
        gym_kwargs: forwarded to ``gym.make`` (obs_mode, num_envs, sim_backend, ...).

    Raises:
        MissingAssetsError: listing every missing package and file, with how to get them.
    """
    if env_id not in MSHAB_SUBTASKS:
        raise KeyError(f"{env_id!r} is not an MS-HAB env id; known: {list(MSHAB_ENV_IDS)}")
    if task not in MSHAB_TASKS:
        raise ValueError(f"MS-HAB task must be one of {list(MSHAB_TASKS)}, got {task!r}")
    if split not in ("train", "val"):
        raise ValueError(f"MS-HAB split must be 'train' or 'val', got {split!r}")
    missing = _missing_prerequisites(env_id, task, split, target)
    if missing:
        listing = "\n".join(f"  - {m}" for m in missing)
        raise MissingAssetsError(
            f"MS-HAB env {env_id!r} ({task}/{split}/{target}) cannot be built; missing:\n{listing}\n{_INSTALL}"
        )
    import gymnasium as gym
    import mshab.envs  # noqa: F401  (registers the MS-HAB env ids)
    from mshab.envs.planner import plan_data_from_file

    paths = mshab_paths(env_id, task, split, target)
    plan_data = plan_data_from_file(paths["task_plan"])
    kwargs: dict[str, Any] = {
        "task_plans": plan_data.plans,
        "scene_builder_cls": plan_data.dataset,
        "robot_uids": "fetch",
        "max_episode_steps": 200,
        **gym_kwargs,
    }
    if "spawn_data" in paths:
        kwargs["spawn_data_fp"] = paths["spawn_data"]
    return gym.make(env_id, **kwargs)
