"""Shared MiniHAB envs (state mode, built once per test session: each costs about a second)."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterator

import pytest
import torch

from mopa_rl.envs import ManiSkillEnv, make_env
from mopa_rl.envs.minihab.demonstrators.arm import ARM_REST, GRIPPER_CLOSE, joint_action


def hold_action(env: ManiSkillEnv, gripper: float = GRIPPER_CLOSE) -> torch.Tensor:
    """Arm and torso held at rest, gripper target ``gripper``, base still: ``(1, 11)``."""
    qpos = env.gym_env.unwrapped.agent.robot.get_qpos()[0].double().numpy()
    arm, torso = joint_action(qpos, ARM_REST)
    return torch.tensor([[*arm, gripper, torso, 0.0, 0.0]], dtype=torch.float32)


@pytest.fixture(scope="session")
def hold() -> Callable[..., torch.Tensor]:
    """:func:`hold_action`: a scripted action that keeps the robot at rest."""
    return hold_action


@pytest.fixture(scope="session")
def minihab_env() -> Iterator[Callable[[str], ManiSkillEnv]]:
    """``minihab_env(env_id)``: a cached state-mode env of that skill."""
    envs: dict[str, ManiSkillEnv] = {}

    def get(env_id: str) -> ManiSkillEnv:
        if env_id not in envs:
            envs[env_id] = make_env(env_id, obs_mode="state", sim_backend="cpu")
        return envs[env_id]

    yield get
    for env in envs.values():
        env.close()


def in_base_frame(sim, world_p: torch.Tensor) -> torch.Tensor:
    """``world_p`` ``(3,)`` in sub-env 0's robot base frame, by hand: the base moves in the plane
    (its yaw is the third joint), so ``R_z(-yaw) (world_p - base)``."""
    base = sim.agent.base_link.pose.p[0]
    yaw = float(sim.agent.robot.get_qpos()[0, 2])
    c, s = math.cos(yaw), math.sin(yaw)
    d = (world_p - base).double()
    return torch.stack([c * d[0] + s * d[1], -s * d[0] + c * d[1], d[2]]).to(world_p.dtype)
