"""MS-HAB's success and fail checks for Pick, Place, Open and Close, plus MiniHAB's dense rewards.

The checks follow ``mshab/envs/sequential_task.py`` (``_pick_check_success``,
``_place_check_success``, ``_open_check_success``, ``_close_check_success``) with MS-HAB's
thresholds, and fix two ManiSkill pitfalls:

- ``Fetch.is_static`` compares *signed* velocities, so any negative velocity passes; we compare
  absolute values.
- ``Fetch.is_grasping`` reads the last physics step's contacts, which right after ``reset()`` belong
  to the previous episode; we also require the object near the gripper, and at step 0 use what
  the episode was initialised with (Place starts with the object in the hand).

All functions take and return batched tensors ``(B, ...)``.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

__all__ = [
    "CLOSE",
    "OPEN",
    "PICK",
    "PLACE",
    "CheckConfig",
    "articulation_checks",
    "articulation_reward",
    "is_static",
    "joint_fraction",
    "pick_checks",
    "pick_reward",
    "place_checks",
    "place_reward",
    "robot_at_rest",
]

#: Fetch's resting joint configuration, ``qpos[3:-2]`` (torso, head pan, shoulder pan, head tilt,
#: shoulder lift, upperarm roll, elbow, forearm roll, wrist flex, wrist roll): ManiSkill's "rest".
REST_QPOS = (0.386, 0.0, -0.370, 0.562, -1.032, 0.695, 0.955, -0.1, 2.077, 0.0)
#: End-effector resting position in the base frame (MS-HAB ``EE_REST_POS_WRT_BASE``).
EE_REST_POS_WRT_BASE = (0.5, 0.0, 1.25)


@dataclass(frozen=True)
class CheckConfig:
    """MS-HAB subtask thresholds (``mshab/envs/planner.py``)."""

    ee_rest_thresh: float = 0.05
    robot_rest_tol: float = 0.2
    robot_rest_tol_grasping: float = 0.6
    torso_rest_tol: float = 0.01
    static_joint_vel: float = 0.2
    static_base_vel: float = 0.05
    cumulative_force_limit: float = 5000.0
    obj_goal_thresh: float = 0.15
    grasp_max_angle: float = 30.0


PICK = CheckConfig(cumulative_force_limit=5000.0)
PLACE = CheckConfig(cumulative_force_limit=7500.0)
OPEN = CheckConfig(cumulative_force_limit=10_000.0)
CLOSE = CheckConfig(cumulative_force_limit=10_000.0)


def is_static(qvel: torch.Tensor, cfg: CheckConfig) -> torch.Tensor:
    """Robot nearly still: ``qvel (B, 15)`` -> ``(B,)`` bool (absolute values, unlike ManiSkill)."""
    body = qvel[:, 3:-2].abs() <= cfg.static_joint_vel
    base = qvel[:, :3].abs() <= cfg.static_base_vel
    return body.all(dim=1) & base.all(dim=1)


def robot_at_rest(qpos: torch.Tensor, grasping: bool, cfg: CheckConfig) -> torch.Tensor:
    """Joints near :data:`REST_QPOS`: ``qpos (B, 15)`` -> ``(B,)`` bool.

    MS-HAB's Pick (``grasping``) allows 0.6 rad on every joint; Place allows 0.2 rad and 1 cm of torso.
    """
    rest = torch.tensor(REST_QPOS, device=qpos.device, dtype=qpos.dtype)
    dist = (qpos[:, 3:-2] - rest).abs()
    if grasping:
        return (dist < cfg.robot_rest_tol_grasping).all(dim=1)
    return (dist[:, 1:] < cfg.robot_rest_tol).all(dim=1) & (dist[:, 0] < cfg.torso_rest_tol)


def _common(
    tcp_pos: torch.Tensor,
    ee_rest_pos: torch.Tensor,
    qvel: torch.Tensor,
    cumulative_force: torch.Tensor,
    cfg: CheckConfig,
) -> dict[str, torch.Tensor]:
    return {
        "ee_rest": torch.linalg.norm(tcp_pos - ee_rest_pos, dim=1) <= cfg.ee_rest_thresh,
        "is_static": is_static(qvel, cfg),
        "cumulative_force_within_limit": cumulative_force < cfg.cumulative_force_limit,
    }


def _settled(checks: dict[str, torch.Tensor]) -> torch.Tensor:
    """The part of every MS-HAB success shared by all skills: end effector and arm at rest,
    robot static, cumulative force within the limit ``(B,)``."""
    return (
        checks["ee_rest"]
        & checks["robot_rest"]
        & checks["is_static"]
        & checks["cumulative_force_within_limit"]
    )


def pick_checks(
    is_grasped: torch.Tensor,
    tcp_pos: torch.Tensor,
    ee_rest_pos: torch.Tensor,
    qpos: torch.Tensor,
    qvel: torch.Tensor,
    cumulative_force: torch.Tensor,
    cfg: CheckConfig = PICK,
) -> dict[str, torch.Tensor]:
    """MS-HAB Pick: grasped, end effector at rest, arm at rest, static, force within limit.

    Args:
        is_grasped: ``(B,)`` bool. tcp_pos / ee_rest_pos: ``(B, 3)`` world positions.
        qpos, qvel: ``(B, 15)``. cumulative_force: ``(B,)`` newtons summed over steps.

    Returns every check ``(B,)`` bool plus ``"success"``.
    """
    checks = {
        "is_grasped": is_grasped,
        **_common(tcp_pos, ee_rest_pos, qvel, cumulative_force, cfg),
    }
    checks["robot_rest"] = robot_at_rest(qpos, grasping=True, cfg=cfg)
    checks["success"] = is_grasped & _settled(checks)
    return checks


def place_checks(
    is_grasped: torch.Tensor,
    obj_pos: torch.Tensor,
    goal_pos: torch.Tensor,
    tcp_pos: torch.Tensor,
    ee_rest_pos: torch.Tensor,
    qpos: torch.Tensor,
    qvel: torch.Tensor,
    cumulative_force: torch.Tensor,
    cfg: CheckConfig = PLACE,
) -> dict[str, torch.Tensor]:
    """MS-HAB Place: released, object within 0.15 m of the goal, end effector and arm at rest,
    static, force within limit. Shapes as in :func:`pick_checks`; ``obj_pos``/``goal_pos`` ``(B, 3)``."""
    checks = {
        "is_grasped": is_grasped,
        **_common(tcp_pos, ee_rest_pos, qvel, cumulative_force, cfg),
    }
    checks["obj_at_goal"] = torch.linalg.norm(obj_pos - goal_pos, dim=1) <= cfg.obj_goal_thresh
    checks["robot_rest"] = robot_at_rest(qpos, grasping=False, cfg=cfg)
    checks["success"] = ~is_grasped & checks["obj_at_goal"] & _settled(checks)
    return checks


def joint_fraction(joint_qpos: torch.Tensor, joint_limits: torch.Tensor) -> torch.Tensor:
    """How far along its range a joint is: ``(B,)`` and limits ``(B, 2)`` -> ``(B,)`` (0 closed)."""
    lo, hi = joint_limits[:, 0], joint_limits[:, 1]
    return (joint_qpos - lo) / (hi - lo)


def articulation_checks(
    verb: str,
    fraction: torch.Tensor,
    threshold: float,
    is_grasped: torch.Tensor,
    tcp_pos: torch.Tensor,
    ee_rest_pos: torch.Tensor,
    qpos: torch.Tensor,
    qvel: torch.Tensor,
    cumulative_force: torch.Tensor,
    cfg: CheckConfig,
) -> dict[str, torch.Tensor]:
    """MS-HAB Open / Close: the joint beyond ``threshold`` of its range (Open: above 0.9, the
    fridge 0.75; Close: below 0.01), then end effector and arm at rest, static, force within limit.
    Holding the handle is reported (``is_grasped``), not required.

    Args:
        verb: ``"open"`` (check ``"articulation_open"``) or ``"close"`` (``"articulation_closed"``).
        fraction: ``(B,)`` the joint's position as a fraction of its range (:func:`joint_fraction`).
        The rest as in :func:`pick_checks`.
    """
    if verb == "open":
        key, done = "articulation_open", fraction > threshold
    elif verb == "close":
        key, done = "articulation_closed", fraction < threshold
    else:
        raise ValueError(f"articulation checks are for 'open' or 'close', got {verb!r}")
    checks = {
        "is_grasped": is_grasped,
        key: done,
        **_common(tcp_pos, ee_rest_pos, qvel, cumulative_force, cfg),
    }
    # MS-HAB holds Open/Close to the non-grasping rest tolerance (0.2 rad, torso 1 cm).
    checks["robot_rest"] = robot_at_rest(qpos, grasping=False, cfg=cfg)
    checks["success"] = done & _settled(checks)
    return checks


def _closeness(d: torch.Tensor, scale: float) -> torch.Tensor:
    return 1.0 - torch.tanh(scale * d)


def pick_reward(
    checks: dict[str, torch.Tensor],
    base_xy: torch.Tensor,
    obj_pos: torch.Tensor,
    tcp_pos: torch.Tensor,
    ee_rest_pos: torch.Tensor,
) -> torch.Tensor:
    """Staged dense reward in [0, 5] ``(B,)``: drive to the object, reach, grasp, return to rest.

    Not grasped: ``nav + reach`` (each in [0, 1]); grasped: ``3 + rest + [arm at rest and static]``;
    success: 5. With ``c(d, k) = 1 - tanh(k * d)``: ``nav = c(max(|base_xy - obj_xy| - 0.6, 0), 2)``,
    ``reach = c(|tcp - obj|, 5)``, ``rest = c(|tcp - ee_rest|, 5)``.
    """
    nav = _closeness((torch.linalg.norm(base_xy - obj_pos[:, :2], dim=1) - 0.6).clamp(min=0), 2.0)
    reach = _closeness(torch.linalg.norm(tcp_pos - obj_pos, dim=1), 5.0)
    rest = _closeness(torch.linalg.norm(tcp_pos - ee_rest_pos, dim=1), 5.0)
    settled = (checks["robot_rest"] & checks["is_static"]).float()
    reward = torch.where(checks["is_grasped"], 3.0 + rest + settled, nav + reach)
    return torch.where(checks["success"], torch.full_like(reward, 5.0), reward)


def place_reward(
    checks: dict[str, torch.Tensor],
    base_xy: torch.Tensor,
    obj_pos: torch.Tensor,
    goal_pos: torch.Tensor,
    tcp_pos: torch.Tensor,
    ee_rest_pos: torch.Tensor,
) -> torch.Tensor:
    """Staged dense reward in [0, 5] ``(B,)``: carry to the goal, release there, return to rest.

    Held: ``nav + place`` (each in [0, 1]); released at the goal: ``3 + rest + [at rest and static]``;
    released elsewhere: 0; success: 5. As in :func:`pick_reward`, with the goal for the object in
    ``nav`` and ``place = c(|obj - goal|, 5)``.
    """
    nav = _closeness((torch.linalg.norm(base_xy - goal_pos[:, :2], dim=1) - 0.6).clamp(min=0), 2.0)
    place = _closeness(torch.linalg.norm(obj_pos - goal_pos, dim=1), 5.0)
    rest = _closeness(torch.linalg.norm(tcp_pos - ee_rest_pos, dim=1), 5.0)
    settled = (checks["robot_rest"] & checks["is_static"]).float()
    released = torch.where(checks["obj_at_goal"], 3.0 + rest + settled, torch.zeros_like(rest))
    reward = torch.where(checks["is_grasped"], nav + place, released)
    return torch.where(checks["success"], torch.full_like(reward, 5.0), reward)


def articulation_reward(
    checks: dict[str, torch.Tensor],
    done_key: str,
    progress: torch.Tensor,
    base_xy: torch.Tensor,
    handle_pos: torch.Tensor,
    tcp_pos: torch.Tensor,
    ee_rest_pos: torch.Tensor,
) -> torch.Tensor:
    """Staged dense reward in [0, 5] ``(B,)`` for Open/Close: reach the handle, move the joint,
    return to rest.

    ``progress`` ``(B,)`` is the fraction of the way from the start to the threshold (clamped to
    [0, 1]). Not there yet: ``0.5 * (nav + reach) + 0.5 * [grasped] + 1.5 * progress`` (nav and
    reach in [0, 1], so at most 3); past the threshold: ``3 + rest + [arm at rest and static]``;
    success: 5. As in :func:`pick_reward`, with the handle for the object and 0.8 m for 0.6 m.
    """
    nav = _closeness(
        (torch.linalg.norm(base_xy - handle_pos[:, :2], dim=1) - 0.8).clamp(min=0), 2.0
    )
    reach = _closeness(torch.linalg.norm(tcp_pos - handle_pos, dim=1), 5.0)
    moving = 0.5 * (nav + reach) + 0.5 * checks["is_grasped"].float() + 1.5 * progress.clamp(0, 1)
    rest = _closeness(torch.linalg.norm(tcp_pos - ee_rest_pos, dim=1), 5.0)
    settled = (checks["robot_rest"] & checks["is_static"]).float()
    reward = torch.where(checks[done_key], 3.0 + rest + settled, moving)
    return torch.where(checks["success"], torch.full_like(reward, 5.0), reward)
