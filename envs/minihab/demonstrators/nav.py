"""Base navigation for the MiniHAB demonstrators: a feedback law from the base pose to (forward,
yaw) rates.

The base drives forward/backward and turns (no lateral motion). The route to a stand pose ``S``
(facing a fixture edge) is: turn toward the approach point ``A`` (:data:`~.layout.APPROACH_BACKOFF`
behind ``S``), drive there, then follow the straight corridor ``A -> S``. Every command is a
function of the current pose only, so the controller resumes from wherever the base is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..layout import APPROACH_BACKOFF, approach_point, wrap_angle

__all__ = ["BaseCommand", "NavConfig", "TrackConfig", "drive_to", "track_pose"]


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
    reverse_speed: float = 0.25  # backing up to retry a corridor entered too far to the side
    corridor_heading: float = 1.2  # entered facing further off than this, the corridor is left
    #: Drive backwards to the approach point where that saves turning (see :func:`drive_to`).
    reverse: bool = False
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
    relative to the stand pose).

    Without lateral motion the base cannot fix a sideways offset without room to drive: too far
    to the side near the end, and not already steering it out, the base backs up straight until
    there is room (more for a larger offset), then drives in again. Testing whether the current
    heading already fixes the offset keeps the two from alternating every few steps.
    """
    if abs(along) < cfg.arrive_along and abs(lateral) < cfg.arrive_lateral:
        err = -yaw_rel  # at the spot: only the final heading is left
        return BaseCommand(*_command(0.0, cfg.k_w * err, cfg), False, err, distance)
    remaining = -along
    predicted = lateral + max(remaining, 0.0) * float(np.tan(np.clip(yaw_rel, -1.2, 1.2)))
    cramped = remaining < 0.1 + 3.0 * abs(lateral)
    # The heading that aims at the centre line a lookahead ahead: driving forward, the base
    # steers toward it; backing up, it turns toward it too, so that the next forward stretch
    # starts out already steering the offset away. (Turning straight while backing undid the
    # forward stretch's steering: back and forth 0.1 m at a time, for 100 steps and more.)
    aim = float(np.arctan2(-lateral, max(cfg.lookahead, remaining)))
    if abs(lateral) >= cfg.arrive_lateral and abs(predicted) >= cfg.arrive_lateral and cramped:
        err = float(wrap_angle(aim - yaw_rel))
        return BaseCommand(*_command(-cfg.reverse_speed, cfg.k_w * err, cfg), False, err, distance)
    err = float(wrap_angle(aim - yaw_rel))
    v = 0.0 if abs(err) > cfg.turn_in_place else _speed(remaining, cfg) * np.cos(err)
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
    # Come in facing away (from the fixture's side), following the corridor would back up and
    # turn for long: go round through the approach point instead. At the spot, just turn.
    facing = abs(yaw_err) < cfg.corridor_heading or (abs(along) < 0.05 and on_line)
    if in_corridor and facing:
        return _follow_corridor(
            along, lateral, float(wrap_angle(base[2] - stand[2])), distance, cfg
        )
    target = approach_point(stand)
    to_target = target - base[:2]
    d = float(np.linalg.norm(to_target))
    if d < 0.1:  # at the approach point: face down the corridor
        return BaseCommand(*_command(0.0, cfg.k_w * yaw_err, cfg), False, yaw_err, distance)
    bearing = float(np.arctan2(to_target[1], to_target[0]))
    err = float(wrap_angle(bearing - base[2]))
    sign = 1.0
    if cfg.reverse and _backing_turns_less(base[2], bearing, float(stand[2])):
        sign, err = -1.0, float(wrap_angle(bearing + np.pi - base[2]))
    v = 0.0 if abs(err) > cfg.turn_in_place else sign * _speed(d, cfg) * np.cos(err)
    return BaseCommand(*_command(v, cfg.k_w * err, cfg), False, err, distance)


def _backing_turns_less(yaw: float, bearing: float, final: float, margin: float = 0.3) -> bool:
    """Whether backing up along ``bearing`` (the direction to the approach point) needs less
    turning than driving forward along it: first to line up, then at the approach point to face
    down the corridor (``final``). E.g. a start between the stand pose and the fixture, facing
    it, backs straight out instead of turning round twice. ``margin`` (rad) keeps the choice from
    flipping while the base turns; along the way to the point the bearing does not change.
    """

    def turns(heading: float) -> float:
        return abs(float(wrap_angle(heading - yaw))) + abs(float(wrap_angle(final - heading)))

    return turns(bearing + np.pi) < turns(bearing) - margin


@dataclass(frozen=True)
class TrackConfig:
    """Gains of :func:`track_pose` (per metre / radian of error) and speed limits."""

    k_along: float = 4.0
    k_yaw: float = 4.0
    k_lateral: float = 8.0
    v_max: float = 1.0
    w_max: float = 1.5


def track_pose(
    base: np.ndarray,
    ref: np.ndarray,
    feedforward: tuple[float, float] = (0.0, 0.0),
    cfg: TrackConfig = TrackConfig(),
    nav: NavConfig = NavConfig(),
) -> tuple[float, float]:
    """Normalized ``(forward, yaw)`` keeping base pose ``(x, y, yaw)`` on a moving ``ref``, forward
    or backward (a Kanayama-style tracker: unlike :func:`drive_to` it never turns around).

    ``feedforward`` is the reference's own ``(forward m/s, yaw rad/s)``; the feedback on the pose
    error comes on top. The furniture demonstrators move ``ref`` with the joint of the drawer or
    door the robot holds, and feed its measured rate forward.
    """
    c, s = np.cos(base[2]), np.sin(base[2])
    d = np.asarray(ref[:2]) - base[:2]
    along, lateral = float(c * d[0] + s * d[1]), float(-s * d[0] + c * d[1])
    v = feedforward[0] + cfg.k_along * along
    # Sideways errors are fixed by steering while moving; the sign of v flips the steering when
    # reversing (backing up with a right turn moves the base to the left).
    w = feedforward[1] + cfg.k_yaw * float(wrap_angle(ref[2] - base[2]))
    w += cfg.k_lateral * v * lateral
    v = float(np.clip(v, -cfg.v_max, cfg.v_max))
    w = float(np.clip(w, -cfg.w_max, cfg.w_max))
    return v / nav.v_full_scale, w / nav.w_full_scale
