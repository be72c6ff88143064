"""State composition: MS-HAB's 42-D layout and the flat fallback (no simulator needed)."""

from __future__ import annotations

import pytest
import torch

from mopa_rl.embodiment import FETCH
from mopa_rl.envs.observations import StateComposer, camera_frames

JOINTS = [
    "root_x_axis_joint",
    "root_y_axis_joint",
    "root_z_rotation_joint",
    "torso_lift_joint",
    "head_pan_joint",
    "shoulder_pan_joint",
    "head_tilt_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
    "r_gripper_finger_joint",
    "l_gripper_finger_joint",
]


def _mshab_obs(b: int = 2, n_joints: int = 15) -> dict:
    g = torch.Generator().manual_seed(0)
    return {
        "agent": {
            "qpos": torch.randn(b, n_joints, generator=g),
            "qvel": torch.randn(b, n_joints, generator=g),
        },
        "extra": {
            "tcp_pose_wrt_base": torch.randn(b, 7, generator=g),
            "goal_pos_wrt_base": torch.randn(b, 3, generator=g),
            "obj_pose_wrt_base": torch.randn(b, 7, generator=g),
            "is_grasped": torch.tensor([True, False][:b]),
        },
    }


def _shapes(obs: dict) -> dict:
    return {g: {k: tuple(v.shape) for k, v in d.items()} for g, d in obs.items()}


def test_mshab_layout_is_42d_in_the_documented_order() -> None:
    obs = _mshab_obs()
    comp = StateComposer(_shapes(obs), JOINTS, FETCH)
    state = comp(obs)
    assert comp.layout.kind == "mshab" and state.shape == (2, 42) and state.dtype == torch.float32
    names = [f.name for f in comp.layout.fields]
    assert names == [
        "agent/qpos",
        "agent/qvel",
        "extra/tcp_pose_wrt_base",
        "extra/obj_pose_wrt_base",  # MS-HAB's order, not the dict's
        "extra/goal_pos_wrt_base",
        "extra/is_grasped",
    ]
    torch.testing.assert_close(
        state[:, 0:12], obs["agent"]["qpos"][:, 3:]
    )  # virtual base joints dropped
    torch.testing.assert_close(state[:, 12:24], obs["agent"]["qvel"][:, 3:])
    torch.testing.assert_close(state[:, 24:31], obs["extra"]["tcp_pose_wrt_base"])
    torch.testing.assert_close(state[:, 31:38], obs["extra"]["obj_pose_wrt_base"])
    torch.testing.assert_close(state[:, 38:41], obs["extra"]["goal_pos_wrt_base"])
    assert state[:, 41].tolist() == [1.0, 0.0]


def test_mshab_layout_keeps_already_reduced_12d_joints() -> None:
    obs = _mshab_obs(n_joints=12)
    comp = StateComposer(_shapes(obs), JOINTS, FETCH)
    torch.testing.assert_close(comp(obs)[:, :12], obs["agent"]["qpos"])


def test_flat_layout_records_every_entry() -> None:
    obs = {
        "agent": {"qpos": torch.zeros(1, 15), "qvel": torch.zeros(1, 15)},
        "extra": {"goal": torch.ones(1, 3)},
    }
    comp = StateComposer(_shapes(obs), JOINTS, FETCH)
    assert comp.layout.kind == "flat"
    assert comp.layout.to_dict()["fields"] == [
        ["agent/qpos", 0, 12],
        ["agent/qvel", 12, 24],
        ["extra/goal", 24, 27],
    ]
    assert comp(obs)[0, 24:].tolist() == [1.0, 1.0, 1.0]
    with pytest.raises(KeyError, match="no field 'extra/nope'"):
        comp.layout.slice("extra/nope")


def test_camera_frames_are_channels_first() -> None:
    rgb = torch.randint(
        0, 255, (2, 4, 5, 3), dtype=torch.uint8, generator=torch.Generator().manual_seed(0)
    )
    out = camera_frames({"cam": {"rgb": rgb}}, "cam", "rgb")
    assert out.shape == (2, 3, 4, 5) and out.is_contiguous()
    assert torch.equal(out[1, 2], rgb[1, :, :, 2])
