"""LeRobot v3.0 export and import: round trips, the on-disk layout, bad datasets, atomic writes."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.parquet as pq
import pytest
import torch

from mopa_rl.data import make_demo_buffer
from mopa_rl.data.buffer import DemoReplayBuffer
from mopa_rl.data.lerobot_export import export_lerobot
from mopa_rl.data.lerobot_mapping import LeRobotMappingError
from mopa_rl.data.lerobot_reader import LeRobotDatasetReader
from mopa_rl.data.lerobot_writer import LeRobotDatasetWriter
from mopa_rl.embodiment import FETCH, Embodiment
from mopa_rl.keys import ACTION_KEY, STATE_KEY, image_key

ROW_KEYS = [
    image_key("fetch_head"),
    image_key("fetch_hand"),
    STATE_KEY,
    ACTION_KEY,
    "terminated",
    "truncated",
    "done",
    "success",
    "fail",
    "step_index",
]


def _demo_buffer(suite: dict[str, Any]) -> DemoReplayBuffer:
    return make_demo_buffer(suite["files"], cache_dir=suite["cache"], progress=False)


def _episodes(buffer: DemoReplayBuffer) -> list[dict[str, Any]]:
    """Per episode: its rows (the keys above), instruction, skill, source, seed."""
    meta, out = buffer.meta, []
    for e in range(len(meta.episodes)):
        start, length = int(meta.episodes.start[e]), int(meta.episodes.length[e])
        rows = buffer.storage.get(torch.arange(start, start + length))
        out.append(
            {
                "rows": {k: rows.get(k).clone() for k in ROW_KEYS},
                "instruction": meta.instructions[int(meta.episodes.instruction_id[e])],
                "skill": meta.skills[int(meta.episodes.skill_id[e])],
                "source": meta.episodes.source[e],
                "seed": meta.episodes.seed[e],
            }
        )
    return out


def _assert_same_episodes(a: DemoReplayBuffer, b: DemoReplayBuffer) -> None:
    assert a.meta.episodes.length.tolist() == b.meta.episodes.length.tolist()
    assert a.meta.episodes.start.tolist() == b.meta.episodes.start.tolist()
    for ea, eb in zip(_episodes(a), _episodes(b), strict=True):
        for key in ROW_KEYS:
            assert torch.equal(ea["rows"][key], eb["rows"][key]), key
        for field in ("instruction", "skill", "source", "seed"):
            assert ea[field] == eb[field], field


@pytest.mark.parametrize("images", ["image", "video"])
def test_export_then_import_gives_back_every_frame(
    suite: dict, tmp_path: Path, images: str
) -> None:
    demo = _demo_buffer(suite)
    out = export_lerobot(demo, tmp_path / "lr", images=images)
    back = make_demo_buffer(out, cache_dir=tmp_path / "cache2", progress=False)
    # Lossless video and PNG images are both exact: frames, actions, flags, boundaries, tasks.
    _assert_same_episodes(demo, back)
    assert back.meta.instructions == demo.meta.instructions
    assert back.meta.skills == demo.meta.skills
    assert (back.meta.state_dim, back.meta.action_dim) == (42, 11)
    sample = back.sample()
    assert sample.get(("vla_action", "chunk")).shape == (64, 4, 11)


def test_export_writes_the_v3_layout(suite: dict, tmp_path: Path) -> None:
    out = export_lerobot(_demo_buffer(suite), tmp_path / "lr", images="video")
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (5, 25, 2)
    head = info["features"]["observation.images.fetch_head"]
    assert head["dtype"] == "video" and head["shape"] == [16, 16, 3]
    assert info["features"]["action"]["names"] == list(FETCH.action_names)
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert key in info["features"]
    assert (out / "videos/observation.images.fetch_hand/chunk-000/file-004.mp4").is_file()
    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    assert data["index"].to_pylist() == list(range(25))
    assert data["timestamp"].to_pylist()[:3] == pytest.approx([0.0, 0.05, 0.1])
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [e["length"] for e in episodes] == [5, 7, 3, 4, 6]
    assert [e["dataset_from_index"] for e in episodes] == [0, 5, 12, 15, 19]
    assert episodes[3]["tasks"] == ["place the bowl"]
    tasks = pq.read_table(out / "meta/tasks.parquet").to_pylist()
    assert [(t["__index_level_0__"], t["task_index"]) for t in tasks] == [
        ("pick up the apple", 0),
        ("place the bowl", 1),
    ]
    stats = json.loads((out / "meta/stats.json").read_text())
    assert np.array(stats["observation.images.fetch_head"]["mean"]).shape == (3, 1, 1)
    assert stats["action"]["count"] == [25]


def test_export_from_trajectory_files_equals_export_of_their_buffer(
    suite: dict, tmp_path: Path
) -> None:
    out = export_lerobot(suite["files"], tmp_path / "lr", cache_dir=suite["cache"])
    back = make_demo_buffer(out, cache_dir=tmp_path / "cache2", progress=False)
    _assert_same_episodes(_demo_buffer(suite), back)


def test_a_failed_export_leaves_nothing_behind(
    suite: dict, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    demo = _demo_buffer(suite)
    calls = {"n": 0}
    original = LeRobotDatasetWriter.add_episode

    def failing(self: LeRobotDatasetWriter, *args: Any, **kwargs: Any) -> int:
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("disk full")
        return original(self, *args, **kwargs)

    monkeypatch.setattr(LeRobotDatasetWriter, "add_episode", failing)
    with pytest.raises(RuntimeError, match="disk full"):
        export_lerobot(demo, tmp_path / "lr")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "src"]


def test_overwrite_replaces_an_existing_dataset_and_refuses_without_it(
    suite: dict, tmp_path: Path
) -> None:
    demo = _demo_buffer(suite)
    out = export_lerobot(demo, tmp_path / "lr")
    with pytest.raises(FileExistsError, match="overwrite"):
        export_lerobot(demo, out)
    export_lerobot(demo, out, overwrite=True)
    assert LeRobotDatasetReader(out).num_frames == 25
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "lr", "src"]


def _foreign_dataset(root: Path, *, action_dim: int, camera: str = "fetch_head") -> Path:
    """A dataset as another tool writes it: only next.done, no mopa_rl columns."""
    feats = {
        f"observation.images.{camera}": {"dtype": "image", "shape": [8, 8, 3], "names": None},
        "observation.state": {"dtype": "float32", "shape": [5], "names": None},
        "action": {"dtype": "float32", "shape": [action_dim], "names": None},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
    }
    rng = np.random.default_rng(0)
    with LeRobotDatasetWriter(root, feats, fps=10) as writer:
        for t, task in ((3, "fold the towel"), (2, "open the door")):
            done = np.zeros(t, dtype=bool)
            done[-1] = True
            writer.add_episode(
                {
                    f"observation.images.{camera}": rng.integers(0, 255, (t, 8, 8, 3), np.uint8),
                    "observation.state": rng.normal(size=(t, 5)).astype(np.float32),
                    "action": rng.normal(size=(t, action_dim)).astype(np.float32),
                    "next.done": done,
                },
                task,
            )
    return root


def test_import_maps_a_foreign_dataset_onto_another_embodiment(tmp_path: Path) -> None:
    robot = Embodiment(
        name="one_arm",
        action_names=("a0", "a1", "base"),
        manip_indices=(0, 1),
        mobile_indices=(2,),
        robot_action_names=("a0", "a1", "held", "base"),
        robot_action_source=(0, 1, None, 2),
        cameras=("wrist",),
    )
    root = _foreign_dataset(tmp_path / "lr", action_dim=4, camera="top")
    reader = LeRobotDatasetReader(root)
    raw = list(reader.iter_episodes(["action", "observation.images.top"]))
    buf = make_demo_buffer(
        root,
        embodiment=robot,
        lerobot_mapping={"cameras": {"wrist": "top"}},
        cache_dir=tmp_path / "cache",
        progress=False,
    )
    assert buf.meta.cameras == ("wrist",) and buf.meta.state_dim == 5
    assert buf.meta.instructions == ["fold the towel", "open the door"]
    assert buf.meta.skills == buf.meta.instructions  # no skill column: the task names the skill
    rows = buf.storage.get(torch.arange(0, 3))
    # native 4-D actions lose the held entry 2
    assert torch.equal(
        rows.get(ACTION_KEY), torch.from_numpy(raw[0].frames["action"][:, [0, 1, 3]])
    )
    expected = torch.from_numpy(raw[0].frames["observation.images.top"]).permute(0, 3, 1, 2)
    assert torch.equal(rows.get(image_key("wrist")), expected)
    assert rows.get("terminated").reshape(-1).tolist() == [False, False, True]


def test_import_names_the_feature_that_does_not_fit(tmp_path: Path) -> None:
    root = _foreign_dataset(tmp_path / "lr", action_dim=7)
    kw: dict[str, Any] = {"cache_dir": tmp_path / "c", "progress": False}
    with pytest.raises(LeRobotMappingError, match=r"robot_type None is no registered embodiment"):
        make_demo_buffer(root, **kw)
    with pytest.raises(LeRobotMappingError, match=r"'observation.images.fetch_hand'.*fetch"):
        make_demo_buffer(root, embodiment="fetch", **kw)
    with pytest.raises(LeRobotMappingError, match=r"'action' has 7 entries.*11.*13"):
        make_demo_buffer(root, embodiment="fetch", cameras=["fetch_head"], **kw)
    with pytest.raises(LeRobotMappingError, match=r"'observation.state' has 5 entries.*42"):
        make_demo_buffer(
            root, embodiment="fetch", cameras=[], lerobot_mapping={"state_dim": 42}, **kw
        )
    with pytest.raises(ValueError, match="action_space='joint'"):
        make_demo_buffer(root, embodiment="fetch", lerobot_mapping={"action_space": "joint"}, **kw)
    with pytest.raises(ValueError, match=r"unknown LeRobot mapping field\(s\) \['camera'\]"):
        make_demo_buffer(root, embodiment="fetch", lerobot_mapping={"camera": {}}, **kw)
    assert not (tmp_path / "c").exists()  # refused before any conversion started


def test_reader_refuses_v2_datasets_naming_the_version(tmp_path: Path) -> None:
    root = _foreign_dataset(tmp_path / "lr", action_dim=11)
    info = json.loads((root / "meta/info.json").read_text())
    (root / "meta/info.json").write_text(json.dumps({**info, "codebase_version": "v2.1"}))
    with pytest.raises(ValueError, match=r"codebase_version.*v2.1"):
        LeRobotDatasetReader(root)


def test_a_lerobot_folder_is_imported_once_then_reused_and_refused_among_other_paths(
    suite: dict, tmp_path: Path
) -> None:
    out = export_lerobot(_demo_buffer(suite), tmp_path / "lr")
    first = make_demo_buffer([out], cache_dir=tmp_path / "cache2", progress=False)
    again = make_demo_buffer(out, cache_dir=tmp_path / "cache2", progress=False)
    assert first.meta.built and not again.meta.built and first.meta.key == again.meta.key
    with pytest.raises(ValueError, match="mix the LeRobot dataset"):
        make_demo_buffer([out, suite["files"][0]], cache_dir=tmp_path / "c3", progress=False)


@pytest.mark.skipif(importlib.util.find_spec("lerobot") is not None, reason="lerobot installed")
def test_the_lerobot_backend_says_what_it_needs(suite: dict, tmp_path: Path) -> None:
    out = export_lerobot(_demo_buffer(suite), tmp_path / "lr")
    with pytest.raises(ImportError, match="backend='lerobot' needs the lerobot package"):
        make_demo_buffer(out, cache_dir=tmp_path / "c", lerobot_backend="lerobot", progress=False)
    assert not [p for p in (tmp_path / "c").iterdir() if p.is_dir()]  # no entry, no .build-*
