"""Demo generation: resume after a crash, and the exact MS-HAB file layout of a real run."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

from mopa_rl.data import MSHABReader
from mopa_rl.data.synthetic import synthetic_episode
from mopa_rl.envs import make_env
from mopa_rl.envs.minihab import demo_generation
from mopa_rl.envs.minihab.demo_generation import DemoJob, generate_demos
from mopa_rl.envs.minihab.recording import EpisodeRecord

REPO = Path(__file__).resolve().parents[3]
SKILL = "MiniHAB-PickApple-v0"


class _FakeWorker:
    """Synthetic episodes: seeds with ``seed % 4 == 2`` fail; optionally crash at a given call."""

    def __init__(self, crash_at: int | None = None) -> None:
        self.calls, self.crash_at = [], crash_at

    def __call__(self, skill: str, seed: int) -> EpisodeRecord:
        self.calls.append(seed)
        if self.crash_at is not None and len(self.calls) == self.crash_at:
            raise KeyboardInterrupt("simulated kill")
        ep = synthetic_episode(np.random.default_rng(seed), 6, image_hw=(8, 8))
        ok = seed % 4 != 2
        return EpisodeRecord(seed=seed, success=ok, steps=6, writer_kwargs=ep)


def test_generation_resumes_after_a_crash_and_keeps_seed_order(tmp_path, monkeypatch) -> None:
    job = DemoJob(
        skills=(SKILL,),
        episodes_per_skill=6,
        seed=100,
        out=tmp_path,
        commit_every=2,
        progress=False,
    )
    crashing = _FakeWorker(crash_at=6)
    monkeypatch.setattr(demo_generation, "_worker_episode", crashing)
    with pytest.raises(KeyboardInterrupt):
        generate_demos(job)
    assert not (tmp_path / f"{SKILL}.h5").exists()  # nothing half-written where readers look
    resumed = _FakeWorker()
    monkeypatch.setattr(demo_generation, "_worker_episode", resumed)
    summary = generate_demos(job)[SKILL]
    assert min(resumed.calls) > 100  # committed episodes were not redone
    wanted = [s for s in range(100, 200) if s % 4 != 2][:6]
    assert summary["seeds"] == wanted and summary["successful"] == 6
    assert summary["failed_seeds"] == [s for s in range(100, wanted[-1]) if s % 4 == 2]
    assert summary["attempted"] == 6 + len(summary["failed_seeds"])
    with MSHABReader(tmp_path / f"{SKILL}.h5", cameras=("fetch_head", "fetch_hand")) as reader:
        assert [t.record["episode_seed"] for t in reader.trajectories] == wanted
        assert all(
            t.record["instruction"] == "pick up the apple from the counter"
            for t in reader.trajectories
        )
    again = _FakeWorker()
    monkeypatch.setattr(demo_generation, "_worker_episode", again)
    generate_demos(job)
    assert again.calls == []  # finished skills are skipped


def _datasets(group: h5py.Group) -> dict[str, h5py.Dataset]:
    out: dict[str, h5py.Dataset] = {}
    group.visititems(
        lambda name, obj: out.__setitem__(name, obj) if isinstance(obj, h5py.Dataset) else None
    )
    return out


def test_files_from_before_the_env_id_prefix_still_grow(tmp_path, monkeypatch) -> None:
    """A file whose env_info has the bare id (written before ids carried the registration
    module) is appended to, and keeps its env_info."""
    monkeypatch.setattr(demo_generation, "_worker_episode", _FakeWorker())
    job = DemoJob(skills=(SKILL,), episodes_per_skill=2, seed=0, out=tmp_path, progress=False)
    generate_demos(job)
    meta_path = tmp_path / f"{SKILL}.json"
    meta = json.loads(meta_path.read_text())
    meta["env_info"]["env_id"] = SKILL
    meta_path.write_text(json.dumps(meta))
    generate_demos(DemoJob(**{**job.__dict__, "episodes_per_skill": 4}))
    meta = json.loads(meta_path.read_text())
    assert meta["env_info"]["env_id"] == SKILL and len(meta["episodes"]) == 4


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_make_demos_script_writes_the_mshab_layout_and_episodes_replay(tmp_path) -> None:
    out = tmp_path / "demos"
    cmd = [
        sys.executable,
        str(REPO / "scripts" / "make_demos.py"),
        f"skill={SKILL}",
        "episodes_per_skill=1",
        "seed=3",
        f"out={out}",
        "workers=1",
        "progress=false",
    ]
    proc = subprocess.run(cmd, cwd=REPO, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    summary = json.loads((out / "summary.json").read_text())[SKILL]
    assert summary["successful"] == 1 and summary["seeds"] == [3]
    meta = json.loads((out / f"{SKILL}.json").read_text())
    # gymnasium.make finds the id from a fresh process (ManiSkill's replay tool)
    assert meta["env_info"]["env_id"] == f"mopa_rl.envs.registration:{SKILL}"
    assert meta["env_info"]["max_episode_steps"] == 200
    (episode,) = meta["episodes"]
    assert {"episode_id", "episode_seed", "control_mode", "elapsed_steps", "instruction"} <= set(
        episode
    )
    assert episode["episode_seed"] == 3 and episode["control_mode"] == "pd_joint_delta_pos"
    with h5py.File(out / f"{SKILL}.h5", "r") as f:
        assert list(f) == ["traj_0"]
        ds = _datasets(f["traj_0"])
        t = ds["actions"].shape[0]
        assert t == episode["elapsed_steps"]
        expected = {
            "actions": ((t, 13), np.float32),
            "terminated": ((t,), np.bool_),
            "truncated": ((t,), np.bool_),
            "success": ((t,), np.bool_),
            "fail": ((t,), np.bool_),
            "rewards": ((t,), np.float32),
            "obs/agent/qpos": ((t + 1, 12), np.float32),
            "obs/agent/qvel": ((t + 1, 12), np.float32),
            "obs/extra/tcp_pose_wrt_base": ((t + 1, 7), np.float32),
            "obs/extra/obj_pose_wrt_base": ((t + 1, 7), np.float32),
            "obs/extra/goal_pos_wrt_base": ((t + 1, 3), np.float32),
            "obs/extra/is_grasped": ((t + 1,), np.bool_),
        }
        for cam in ("fetch_head", "fetch_hand"):
            expected[f"obs/sensor_data/{cam}/rgb"] = ((t + 1, 128, 128, 3), np.uint8)
            expected[f"obs/sensor_param/{cam}/intrinsic_cv"] = ((t + 1, 3, 3), np.float32)
            expected[f"obs/sensor_param/{cam}/extrinsic_cv"] = ((t + 1, 3, 4), np.float32)
            expected[f"obs/sensor_param/{cam}/cam2world_gl"] = ((t + 1, 4, 4), np.float32)
        states = {k: v for k, v in ds.items() if k.startswith("env_states/")}
        assert "env_states/articulations/fetch" in states
        assert all(v.shape[0] == t + 1 and v.dtype == np.float32 for v in states.values())
        assert set(ds) - set(states) == set(expected)
        for name, (shape, dtype) in expected.items():
            assert ds[name].shape == shape and ds[name].dtype == dtype, name
        assert ds["obs/sensor_data/fetch_head/rgb"].compression == "gzip"
        assert ds["success"][-1] and ds["terminated"][-1] and not ds["truncated"][()].any()
        assert not ds["actions"][:, [8, 9]].any()  # MS-HAB keeps the head still
    with MSHABReader(out / f"{SKILL}.h5") as reader:
        ep = reader.read(0, images=False)
    env = make_env(SKILL, obs_mode="state", sim_backend="cpu")  # replay from the recorded seed
    try:
        td = env.reset(seed=ep.episode_seed)
        states = [td["observation", "state"][0]]
        for a in ep.action:
            td = env.step(td.set("action", torch.as_tensor(a)[None]))["next"]
            states.append(td["observation", "state"][0])
        np.testing.assert_allclose(torch.stack(states).numpy(), ep.state, atol=1e-5)
    finally:
        env.close()


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_articulated_skills_write_demos_that_read_back(tmp_path) -> None:
    skills = ("MiniHAB-OpenFridge-v0", "MiniHAB-OpenDrawer-v0", "MiniHAB-CloseDrawer-v0")
    job = DemoJob(
        skills=skills, episodes_per_skill=1, seed=7, out=tmp_path, image_size=64, progress=False
    )
    summary = generate_demos(job)
    for skill in skills:
        assert summary[skill]["successful"] == 1
        with MSHABReader(tmp_path / f"{skill}.h5", cameras=("fetch_head", "fetch_hand")) as r:
            (episode,) = list(r)
        assert episode.success[-1] and not episode.fail.any()
        assert episode.images["fetch_head"].shape[1:] == (64, 64, 3)
        assert ("open" if "Open" in skill else "close") in episode.instruction


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_demos_with_decimated_robot_meshes_differ_only_in_the_pictures(tmp_path) -> None:
    skill = "MiniHAB-CloseDrawer-v0"
    episodes = {}
    for name, keep in (("orig", None), ("lod", 0.25)):
        job = DemoJob(
            skills=(skill,),
            episodes_per_skill=1,
            seed=3,
            out=tmp_path / name,
            image_size=64,
            progress=False,
            robot_mesh_keep=keep,
        )
        generate_demos(job)
        info = json.loads((tmp_path / name / f"{skill}.json").read_text())["env_info"]
        assert info.get("robot_mesh_keep") == keep
        with MSHABReader(tmp_path / name / f"{skill}.h5", cameras=("fetch_head",)) as r:
            (episodes[name],) = list(r)
    a, b = episodes["orig"], episodes["lod"]
    np.testing.assert_array_equal(a.action, b.action)  # the same demonstrator decisions
    np.testing.assert_array_equal(a.state, b.state)  # and the same simulation
    diff = np.abs(a.images["fetch_head"].astype(float) - b.images["fetch_head"].astype(float))
    assert 0 < diff.mean() < 20
