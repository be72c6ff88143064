"""Synthetic MS-HAB-format episodes, for tests and benchmarks (no simulator needed).

Images are blocky patterns that scroll with time plus one bit of noise, which gzip compresses about
2.8x (rendered scenes compress a little better); states and actions are bounded random walks.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mopa_rl.data.mshab_writer import MSHABTrajectoryWriter
from mopa_rl.embodiment import FETCH

__all__ = ["SYNTHETIC_ENV_INFO", "synthetic_episode", "write_synthetic_file"]

SYNTHETIC_ENV_INFO: dict[str, Any] = {
    "env_id": "SyntheticSubtask-v0",
    "env_kwargs": {"robot_uids": "fetch", "control_mode": "pd_joint_delta_pos", "obs_mode": "rgb"},
    "max_episode_steps": 200,
}


def _images(rng: np.random.Generator, frames: int, hw: tuple[int, int]) -> np.ndarray:
    """``uint8 (frames, H, W, 3)``."""
    h, w = hw
    block = max(1, min(h, w) // 16)
    base = rng.integers(0, 255, (-(-h // block), -(-w // block), 3), dtype=np.uint8)
    big = np.repeat(np.repeat(base, block, 0), block, 1)[:h, :w]
    cols = (np.arange(w)[None, :] + np.arange(frames)[:, None]) % w  # scroll one pixel per frame
    out = big[:, cols].transpose(1, 0, 2, 3)  # (frames, H, W, 3)
    return out + rng.integers(0, 2, out.shape, dtype=np.uint8)


def _walk(rng: np.random.Generator, rows: int, dim: int, scale: float = 0.05) -> np.ndarray:
    return np.cumsum(rng.normal(0.0, scale, (rows, dim)), axis=0).astype(np.float32)


def synthetic_episode(
    rng: np.random.Generator,
    length: int,
    *,
    image_hw: tuple[int, int] = (128, 128),
    cameras: Sequence[str] = FETCH.cameras,
    virtual_joints: bool = False,
    head_action: float = 0.0,
) -> dict[str, Any]:
    """Arguments for :meth:`MSHABTrajectoryWriter.add_episode` (minus the seed) for ``length`` steps.

    ``virtual_joints=True`` gives 15-D qpos/qvel with Fetch's 3 base joints first; ``head_action``
    sets the (normally zero) head entries 8 and 9 of the 13-D actions.
    """
    t = length
    joints = 15 if virtual_joints else 12
    obs = {
        "agent": {"qpos": _walk(rng, t + 1, joints), "qvel": _walk(rng, t + 1, joints)},
        "extra": {
            "tcp_pose_wrt_base": _walk(rng, t + 1, 7),
            "obj_pose_wrt_base": _walk(rng, t + 1, 7),
            "goal_pos_wrt_base": _walk(rng, t + 1, 3),
            "is_grasped": rng.random(t + 1) < 0.5,
        },
        "sensor_data": {cam: {"rgb": _images(rng, t + 1, image_hw)} for cam in cameras},
    }
    actions = rng.uniform(-1.0, 1.0, (t, FETCH.robot_action_dim)).astype(np.float32)
    actions[:, list(FETCH.held_indices)] = head_action
    success = np.zeros(t, dtype=bool)
    success[-max(1, t // 10) :] = True
    terminated = np.zeros(t, dtype=bool)
    terminated[-1] = True
    return {
        "obs": obs,
        "actions": actions,
        "terminated": terminated,
        "truncated": np.zeros(t, dtype=bool),
        "success": success,
        "fail": np.zeros(t, dtype=bool),
    }


def write_synthetic_file(
    path: str | Path,
    lengths: Sequence[int],
    *,
    seed: int = 0,
    image_hw: tuple[int, int] = (128, 128),
    instruction: str | None = None,
    **episode_kwargs: Any,
) -> Path:
    """Write one synthetic MS-HAB file with an episode of each length; returns the ``.h5`` path."""
    rng = np.random.default_rng(seed)
    with MSHABTrajectoryWriter(path, SYNTHETIC_ENV_INFO, overwrite=True) as writer:
        for i, length in enumerate(lengths):
            ep = synthetic_episode(rng, length, image_hw=image_hw, **episode_kwargs)
            writer.add_episode(**ep, episode_seed=seed * 100_000 + i, instruction=instruction)
    return writer.path
