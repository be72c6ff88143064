"""Episode layouts, stand poses and the arm IK: geometry only, no simulation."""

from __future__ import annotations

import numpy as np
import pytest

from mopa_rl.envs.minihab.demonstrators.arm import ARM_REST
from mopa_rl.envs.minihab.episode import (
    ARM_NOISE,
    FURNITURE_START_BOX,
    HEADING_NOISE,
    KEEP_OUT,
    START_CLEARANCE,
    START_RADIUS,
    TARGET_DEPTH,
    sample_furniture_layout,
    sample_layout,
)
from mopa_rl.envs.minihab.kinematics import FetchArmIK
from mopa_rl.envs.minihab.layout import (
    COUNTER,
    FRIDGE_SLOT,
    MIN_STANDOFF,
    OBSTACLES,
    TABLE,
    in_room,
    stand_pose,
    wrap_angle,
)
from mopa_rl.envs.minihab.objects import sample_objects

SKILLS = [("pick", "apple"), ("pick", "bowl"), ("place", "apple"), ("place", "bowl")]


@pytest.mark.parametrize(("verb", "obj"), SKILLS)
def test_layouts_keep_their_guarantees(verb: str, obj: str) -> None:
    for seed in range(60):
        objects = sample_objects(np.random.default_rng([seed, 1]))
        lay = sample_layout(np.random.default_rng([seed, 2]), verb, obj, objects)
        target = lay.target
        assert target.fixture is (COUNTER if verb == "pick" else TABLE)
        mid, inward, _, _ = target.fixture.edge(target.side)
        assert TARGET_DEPTH[0] <= (target.xy - mid) @ inward <= TARGET_DEPTH[1]
        start = lay.robot[:2]
        assert np.linalg.norm(start - target.xy) <= START_RADIUS
        assert in_room(start, 0.5) and not any(
            f.contains(start, START_CLEARANCE - 1e-9) for f in OBSTACLES
        )
        _assert_faces(lay.robot, target.xy)
        assert np.abs(lay.arm_noise).max() <= ARM_NOISE[1] and np.abs(lay.arm_noise).max() > 0
        assert (obj in lay.objects) == (verb == "pick")
        if verb == "place":
            assert np.linalg.norm(lay.goal[:2] - target.xy) < 1e-9 and lay.goal[2] >= TABLE.height
        specs = objects.all()
        for name, pose in lay.objects.items():
            if np.allclose(pose.xyz[:2], target.xy):
                continue
            assert (
                np.linalg.norm(pose.xyz[:2] - target.xy) >= KEEP_OUT + specs[name].footprint - 1e-9
            )


def _assert_faces(robot: np.ndarray, target_xy: np.ndarray) -> None:
    """MS-HAB's spawn: the base faces the target up to the clipped heading noise."""
    bearing = np.arctan2(*(target_xy - robot[:2])[::-1])
    assert abs(wrap_angle(robot[2] - bearing)) <= HEADING_NOISE[1] + 1e-9


def test_pick_starts_cover_the_disk_around_the_target() -> None:
    """Uniform over the free area within the radius: near and far starts both occur."""
    objects = sample_objects(np.random.default_rng(0))
    dists = [
        np.linalg.norm(
            sample_layout(np.random.default_rng([s, 2]), "pick", "apple", objects).robot[:2]
            - sample_layout(np.random.default_rng([s, 2]), "pick", "apple", objects).target.xy
        )
        for s in range(200)
    ]
    assert min(dists) < 0.9 and max(dists) > 1.8


@pytest.mark.parametrize(
    ("verb", "name"), [("open", "drawer"), ("open", "fridge"), ("close", "drawer")]
)
def test_furniture_starts_lie_in_the_mshab_box_facing_the_handle(verb: str, name: str) -> None:
    objects = sample_objects(np.random.default_rng(0))
    d0, d1, half = FURNITURE_START_BOX[name]
    for seed in range(40):
        lay = sample_furniture_layout(np.random.default_rng([seed, 2]), verb, name, objects)
        if name == "drawer":
            from mopa_rl.envs.minihab.furniture import DRAWER

            origin = DRAWER.handle_at(0.0)[:2]
        else:
            origin = np.array(FRIDGE_SLOT.center)
        rel = lay.robot[:2] - origin
        assert d0 <= -rel[1] <= d1 and abs(rel[0]) <= half  # both open toward -y
        _assert_faces(lay.robot, lay.target.xy)
        assert np.abs(lay.arm_noise).max() <= ARM_NOISE[1]


def test_layout_is_a_function_of_the_generator_seed() -> None:
    objects = sample_objects(np.random.default_rng(3))
    a = sample_layout(np.random.default_rng(7), "pick", "bowl", objects)
    b = sample_layout(np.random.default_rng(7), "pick", "bowl", objects)
    np.testing.assert_array_equal(a.robot, b.robot)
    assert all(np.array_equal(a.objects[k].xyz, b.objects[k].xyz) for k in a.objects)
    with pytest.raises(ValueError, match="verb must be"):
        sample_layout(np.random.default_rng(0), "push", "bowl", objects)


def test_stand_pose_faces_the_edge_at_reach() -> None:
    target = COUNTER.point("-y", 0.3, 0.2)
    x, y, yaw = stand_pose(target, COUNTER, "-y")
    assert yaw == pytest.approx(np.pi / 2)  # the counter is north of the robot
    assert x == pytest.approx(target[0]) and target[1] - y == pytest.approx(0.58)
    deep = COUNTER.point("-y", 0.0, 0.3)
    assert COUNTER.edge("-y")[0][1] - stand_pose(deep, COUNTER, "-y")[1] == pytest.approx(
        MIN_STANDOFF
    )


def test_closed_form_ik_matches_the_urdf_chain_over_the_workspace() -> None:
    ik = FetchArmIK()
    for x in np.linspace(0.55, 0.75, 3):
        for y in np.linspace(-0.2, 0.2, 3):
            for z in (0.78, 0.9, 1.02):
                q = ik.closed_form(np.array([x, y, z]), torso=0.386)
                assert q is not None, (x, y, z)
                m = ik.fk(0.386, q)
                np.testing.assert_allclose(m[:3, 3], [x, y, z], atol=1e-4)
                np.testing.assert_allclose(m[:3, 0], [0, 0, -1], atol=1e-6)  # gripper points down
    assert ik.closed_form(np.array([1.5, 0.0, 0.9]), torso=0.386) is None  # out of reach
    rest = ik.fk(0.386, ARM_REST)[:3, 3]
    np.testing.assert_allclose(rest, [0.5, 0.0, 1.25], atol=0.015)  # MS-HAB's resting position


def test_closed_form_ik_handles_a_horizontal_approach() -> None:
    ik = FetchArmIK()  # e.g. a drawer handle: gripper pointing straight ahead
    target = np.array([0.75, -0.1, 0.7])
    sol = ik.solve(target, torso=0.2, pitch=0.0)
    assert sol is not None and sol.error < 1e-3
    m = ik.fk(0.2, sol.q)
    heading = np.arctan2(target[1], target[0] - ik.geo.pan_x)
    np.testing.assert_allclose(m[:3, 0], [np.cos(heading), np.sin(heading), 0.0], atol=1e-6)


@pytest.mark.parametrize("pitch", [np.pi / 2, 0.3])
def test_refinement_fixes_a_perturbed_seed(pitch: float) -> None:
    ik = FetchArmIK()
    target = np.array([0.65, 0.1, 0.85])
    q = ik.closed_form(target, torso=0.386, pitch=pitch)
    sol = ik.refine(target, 0.386, q + np.array([0.02, -0.03, 0, 0.03, 0, -0.02, 0]), pitch=pitch)
    assert sol.error < 1e-3
    assert ik._residual(target, 0.386, sol.q, pitch)[0][3:].max() < 1e-3  # approach restored
