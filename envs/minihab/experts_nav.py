"""Base navigation for the MiniHAB experts: a feedback law from the base pose to (forward, yaw) rates.

The base drives forward/backward and turns (no lateral motion). The route to a stand pose ``S``
(facing a fixture edge) is: turn toward the approach point ``A`` (:data:`~.layout.APPROACH_BACKOFF`
behind ``S``), drive there, then follow the straight corridor ``A -> S``. Every command is a
function of the current pose only, so the controller resumes from wherever the base is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .layout import APPROACH_BACKOFF, approach_point, wrap_angle

__all__ = ["BaseCommand", "NavConfig", "drive_to"]


@dataclass(frozen=True)
class NavConfig:
    """Gains and tolerances (metres, radians, m/s, rad/s)."""

    v_max: float = 0.8
    w_max: float = 2.4
    k_v: float = 4.0
    v_min: float = 0.06  # no crawling in on an exponential approach
    k_w: float = 3.0
    turn_in_place: float = 0.35  # heading error above which the base only turns
    corridor_width: float = 0.2  # lateral offset within which the corridor is followed
    lookahead: float = 0.15
    arrive_along: float = 0.03
    arrive_lateral: float = 0.05  # the arm works in the current base frame: a few cm are fine
    arrive_yaw: float = 0.05
    reverse_speed: float = 0.15  # backing up to retry a corridor entered too far to the side
    v_full_scale: float = 1.0  # base action 1 = this forward speed (ManiSkill's Fetch: 1 m/s)
    w_full_scale: float = 3.14  # base action 1 = this yaw rate (ManiSkill's Fetch: 3.14 rad/s)


@dataclass(frozen=True)
class BaseCommand:
    """Normalized base action ``(forward, yaw)`` in [-1, 1] and route facts for the arm logic."""

    forward: float
    yaw: float
    arrived: bool
    heading_error: float  # to the current waypoint: small means the base drives straight
    distance: float  # base centre to the stand pose


def _command(v: float, w: float, cfg: NavConfig) -> tuple[float, float]:
    v = float(np.clip(v, -cfg.v_max, cfg.v_max))
    w = float(np.clip(w, -cfg.w_max, cfg.w_max))
    return v / cfg.v_full_scale, w / cfg.w_full_scale


def _follow_corridor(
    along: float, lateral: float, yaw_rel: float, distance: float, cfg: NavConfig
) -> BaseCommand:
    """Steer onto the corridor's centre line while closing the distance (``yaw_rel``: heading
    relative to the stand pose). Too far to the side near the end, the base backs up: without
    lateral motion it cannot correct an offset without room to drive."""
    if abs(along) < cfg.arrive_along and abs(lateral) < cfg.arrive_lateral:
        err = -yaw_rel  # at the spot: only the final heading is left
        return BaseCommand(*_command(0.0, cfg.k_w * err, cfg), False, err, distance)
    if abs(lateral) >= cfg.arrive_lateral and along > -0.1:
        err = float(wrap_angle(np.arctan2(lateral, cfg.lookahead) - yaw_rel))
        return BaseCommand(*_command(-cfg.reverse_speed, cfg.k_w * err, cfg), False, err, distance)
    err = float(wrap_angle(np.arctan2(-lateral, max(cfg.lookahead, -along)) - yaw_rel))
    v = 0.0 if abs(err) > cfg.turn_in_place else _speed(-along, cfg) * np.cos(err)
    return BaseCommand(*_command(v, cfg.k_w * err, cfg), False, err, distance)


def _speed(remaining: float, cfg: NavConfig) -> float:
    """Signed speed that closes ``remaining`` metres: proportional, but at least ``v_min``."""
    return float(np.sign(remaining) * max(cfg.k_v * abs(remaining), cfg.v_min))


def drive_to(base: np.ndarray, stand: np.ndarray, cfg: NavConfig = NavConfig()) -> BaseCommand:
    """Command for base pose ``(x, y, yaw)`` to reach ``stand`` ``(x, y, yaw)`` (world frame)."""
    heading = np.array([np.cos(stand[2]), np.sin(stand[2])])
    normal = np.array([-heading[1], heading[0]])
    rel = base[:2] - stand[:2]
    along, lateral = float(rel @ heading), float(rel @ normal)
    distance = float(np.linalg.norm(rel))
    yaw_err = float(wrap_angle(stand[2] - base[2]))
    on_line = abs(lateral) < cfg.arrive_lateral
    if abs(along) < cfg.arrive_along and on_line and abs(yaw_err) < cfg.arrive_yaw:
        return BaseCommand(0.0, 0.0, True, 0.0, distance)
    in_corridor = -(APPROACH_BACKOFF + 0.2) <= along <= 0.05 and abs(lateral) <= cfg.corridor_width
    if in_corridor:
        return _follow_corridor(
            along, lateral, float(wrap_angle(base[2] - stand[2])), distance, cfg
        )
    target = approach_point(stand)
    to_target = target - base[:2]
    err = float(wrap_angle(np.arctan2(to_target[1], to_target[0]) - base[2]))
    d = float(np.linalg.norm(to_target))
    v = 0.0 if abs(err) > cfg.turn_in_place else _speed(d, cfg) * np.cos(err)
    return BaseCommand(*_command(v, cfg.k_w * err, cfg), False, err, distance)
