"""Demo buffers over files that ManiSkill's own ``RecordEpisode`` writes for built-in tasks (two
tasks, two robots, flat and dict state, one RGB case), and the errors for files that cannot be used."""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch

import mopa_rl.envs  # noqa: F401  (fixes ManiSkill's asset folder before mani_skill is imported)
from mopa_rl.data import make_demo_buffer
from mopa_rl.data.errors import DemoFormatError
from mopa_rl.keys import ACTION_KEY, STATE_KEY, image_key

pytestmark = pytest.mark.sim

STEPS = 6


def _flatten(obs: dict, out: list[np.ndarray]) -> list[np.ndarray]:
    """The env's own observation, agent then extra leaves in the env's dict order."""
    for value in obs.values():
        if isinstance(value, dict):
            _flatten(value, out)
        else:
            arr = np.asarray(value.cpu() if isinstance(value, torch.Tensor) else value)
            out.append(arr.reshape(arr.shape[0], -1).astype(np.float32))
    return out


def record(
    folder: Path, env_id: str, robot: str, obs_mode: str, control_mode: str, episodes: int = 2
) -> tuple[Path, list[dict]]:
    """Record ``episodes`` random episodes with ManiSkill's RecordEpisode; returns the h5 path and,
    per episode, the observations (as the env returned them) and actions."""
    import gymnasium as gym
    from mani_skill.utils.wrappers import RecordEpisode

    env = gym.make(
        env_id,
        robot_uids=robot,
        obs_mode=obs_mode,
        control_mode=control_mode,
        sim_backend="cpu",
        render_backend="cpu",
    )
    name = f"{env_id}.{robot}.{obs_mode}"
    env = RecordEpisode(env, str(folder), trajectory_name=name, save_video=False)
    env.action_space.seed(0)
    raw = []
    for seed in range(episodes):
        obs, _ = env.reset(seed=seed)
        frames, actions = [obs], []
        for _ in range(STEPS):
            actions.append(env.action_space.sample())
            obs, *_ = env.step(actions[-1])
            frames.append(obs)
        raw.append({"frames": frames, "actions": np.stack(actions).astype(np.float32)})
    env.close()
    return folder / f"{name}.h5", raw


def _state(frames: list, drop_virtual: int = 0) -> np.ndarray:
    """Expected state rows (observations 0..T-1) from the env's observations."""
    rows = []
    for obs in frames[:-1]:
        if not isinstance(obs, dict):
            rows.append(np.asarray(obs.cpu()).reshape(1, -1))
            continue
        parts = []
        for group in ("agent", "extra"):
            for key, value in obs[group].items():
                arr = _flatten({key: value}, [])[0]
                if group == "agent" and key in ("qpos", "qvel"):
                    arr = arr[:, drop_virtual:]
                parts.append(arr)
        rows.append(np.concatenate(parts, axis=1))
    return np.concatenate(rows).astype(np.float32)


def _episode_rows(buf, index: int):
    start, length = (int(buf.meta.episodes.start[index]), int(buf.meta.episodes.length[index]))
    return buf.storage.get(torch.arange(start, start + length))


def test_panda_pick_cube_dict_state_and_end_effector_actions(tmp_path: Path) -> None:
    path, raw = record(tmp_path, "PickCube-v1", "panda", "state_dict", "pd_ee_delta_pose")
    buf = make_demo_buffer(path, cache_dir=tmp_path / "cache", progress=False, batch_size=8)
    assert buf.meta.embodiment == "panda_ee_delta_pose" and buf.meta.action_dim == 7
    assert buf.meta.cameras == () and buf.meta.state_layout["name"] == "generic"
    for i, ep in enumerate(raw):
        rows = _episode_rows(buf, i)
        np.testing.assert_allclose(rows[STATE_KEY].numpy(), _state(ep["frames"]), atol=1e-6)
        np.testing.assert_array_equal(rows[ACTION_KEY].numpy(), ep["actions"])
    assert buf.meta.state_dim == _state(raw[0]["frames"]).shape[1]
    assert buf.sample()["vla_action", "chunk"].shape == (8, 4, 7)


def test_panda_flat_state_and_joint_delta_actions(tmp_path: Path) -> None:
    path, raw = record(tmp_path, "PickCube-v1", "panda", "state", "pd_joint_delta_pos")
    buf = make_demo_buffer(path, cache_dir=tmp_path / "cache", progress=False)
    assert buf.meta.embodiment == "panda_joint_delta_pos" and buf.meta.action_dim == 8
    assert buf.meta.state_layout == {"name": "flat", "blocks": [["obs", buf.meta.state_dim, 0]]}
    rows = _episode_rows(buf, 1)
    np.testing.assert_allclose(rows[STATE_KEY].numpy(), _state(raw[1]["frames"]), atol=1e-6)
    np.testing.assert_array_equal(rows[ACTION_KEY].numpy(), raw[1]["actions"])


def test_fetch_push_cube_drops_virtual_joints_and_the_head(tmp_path: Path) -> None:
    path, raw = record(tmp_path, "PushCube-v1", "fetch", "state_dict", "pd_joint_delta_pos")
    with pytest.warns(UserWarning, match="held action entries"):  # random actions move the head
        buf = make_demo_buffer(path, cache_dir=tmp_path / "cache", progress=False)
    assert buf.meta.embodiment == "fetch" and buf.meta.action_dim == 11
    rows = _episode_rows(buf, 0)
    # ManiSkill lists Fetch's virtual base joints (x, y, yaw) first in qpos and qvel
    np.testing.assert_allclose(rows[STATE_KEY].numpy(), _state(raw[0]["frames"], 3), atol=1e-6)
    whole_body = raw[0]["actions"][:, [0, 1, 2, 3, 4, 5, 6, 7, 10, 11, 12]]
    np.testing.assert_array_equal(rows[ACTION_KEY].numpy(), whole_body)


@pytest.mark.render
def test_rgb_file_stores_the_task_camera(tmp_path: Path) -> None:
    path, raw = record(tmp_path, "PickCube-v1", "panda", "rgb", "pd_ee_delta_pose", episodes=1)
    buf = make_demo_buffer(path, cache_dir=tmp_path / "cache", progress=False)
    assert buf.meta.cameras == ("base_camera",)
    rows = _episode_rows(buf, 0)
    want = np.concatenate(
        [np.asarray(f["sensor_data"]["base_camera"]["rgb"]) for f in raw[0]["frames"][:-1]]
    )
    np.testing.assert_array_equal(rows[image_key("base_camera")].permute(0, 2, 3, 1).numpy(), want)


def test_unusable_files_name_the_file_key_and_what_is_needed(tmp_path: Path) -> None:
    none, _ = record(tmp_path, "PickCube-v1", "panda", "none", "pd_joint_delta_pos", episodes=1)
    with pytest.raises(DemoFormatError, match="replay_trajectory") as err:
        make_demo_buffer(none, cache_dir=tmp_path / "c", progress=False)
    assert err.value.path == str(none) and err.value.key == "obs"

    path, _ = record(tmp_path, "PickCube-v1", "panda", "state", "pd_joint_target_delta_pos", 1)
    with pytest.raises(
        DemoFormatError, match=r"pd_joint_target_delta_pos.*register_embodiment"
    ) as err:
        make_demo_buffer(path, cache_dir=tmp_path / "c", progress=False)
    assert err.value.path == str(path.with_suffix(".json")) and err.value.key == "control_mode"

    flat, _ = record(tmp_path, "PickCube-v1", "panda", "state", "pd_joint_delta_pos", 1)
    with h5py.File(flat, "a") as f:
        del f["traj_0/actions"]
    with pytest.raises(DemoFormatError, match="no recorded actions") as err:
        make_demo_buffer(flat, cache_dir=tmp_path / "c", progress=False)
    assert (err.value.traj, err.value.key) == ("traj_0", "actions")

    meta = json.loads(flat.with_suffix(".json").read_text())
    del meta["env_info"]["env_kwargs"]["robot_uids"]
    flat.with_suffix(".json").write_text(json.dumps(meta))
    with pytest.raises(DemoFormatError, match="pass embodiment=") as err:
        make_demo_buffer(flat, cache_dir=tmp_path / "c", progress=False)
    assert err.value.key == "env_info.env_kwargs.robot_uids"


def test_files_of_different_robots_are_not_mixed(tmp_path: Path) -> None:
    a, _ = record(tmp_path / "a", "PickCube-v1", "panda", "state_dict", "pd_joint_delta_pos", 1)
    b, _ = record(tmp_path / "b", "PushCube-v1", "fetch", "state_dict", "pd_joint_delta_pos", 1)
    with pytest.raises(DemoFormatError, match="embodiment fetch differs") as err:
        make_demo_buffer([a, b], cache_dir=tmp_path / "c", progress=False)
    assert err.value.path == str(b)


def test_a_fixed_base_arm_buffer_trains_the_state_policy(tmp_path: Path) -> None:
    """Panda has no mobility branch (d_mob = 0): the coupled loss is finite, its mobile term 0."""
    from mopa_rl.models import MLPConfig, PolicyConfig, make_policy
    from mopa_rl.objectives import CoupledFlowMatchingLoss

    path, _ = record(tmp_path, "PickCube-v1", "panda", "state_dict", "pd_ee_delta_pose")
    buf = make_demo_buffer(path, cache_dir=tmp_path / "cache", progress=False, batch_size=8)
    cfg = PolicyConfig(
        architecture="state_mlp",
        mlp=MLPConfig(width=32, depth=2),
        embodiment=buf.meta.embodiment,
        state_dim=buf.meta.state_dim,
    )
    policy = make_policy(cfg, norm_stats=buf.norm_stats)
    loss = CoupledFlowMatchingLoss(policy, generator=torch.Generator().manual_seed(0))
    out = loss(buf.sample())
    assert torch.isfinite(out["loss"]) and out["loss_mob"].item() == 0.0
    out["loss"].backward()
