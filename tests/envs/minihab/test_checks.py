"""MS-HAB success/fail checks: unit behaviour, and detection on scripted successes and failures."""

from __future__ import annotations

import math

import pytest
import torch
from mani_skill.utils.structs import Pose

from mopa_rl.envs.minihab import checks as C
from mopa_rl.envs.minihab.demonstrators.arm import GRIPPER_CLOSE, GRIPPER_OPEN
from mopa_rl.envs.minihab.grasps import grasp_in_gripper, held_finger_opening

REST = torch.tensor([[0.0, 0.0, 0.0, *C.REST_QPOS, 0.02, 0.02]])


def test_is_static_compares_absolute_velocities() -> None:
    qvel = torch.zeros(2, 15)
    qvel[0, 7] = -0.5  # a fast *negative* joint velocity: ManiSkill's Fetch.is_static passes it
    qvel[1, 0] = 0.01
    assert C.is_static(qvel, C.PICK).tolist() == [False, True]


def test_pick_and_place_need_every_check() -> None:
    qvel = torch.zeros(1, 15)
    tcp = torch.tensor([[1.0, 1.0, 1.25]])
    ok = dict(
        tcp_pos=tcp,
        ee_rest_pos=tcp + 0.01,
        qpos=REST,
        qvel=qvel,
        cumulative_force=torch.tensor([10.0]),
    )
    yes, no = torch.tensor([True]), torch.tensor([False])
    assert C.pick_checks(is_grasped=yes, **ok)["success"].item()
    assert not C.pick_checks(is_grasped=no, **ok)["success"].item()
    assert not C.pick_checks(is_grasped=yes, **{**ok, "ee_rest_pos": tcp + 0.1})["success"].item()
    forced = C.pick_checks(is_grasped=yes, **{**ok, "cumulative_force": torch.tensor([6000.0])})
    assert not forced["cumulative_force_within_limit"].item() and not forced["success"].item()
    goal = torch.tensor([[0.0, 0.0, 0.8]])
    placed = C.place_checks(is_grasped=no, obj_pos=goal + 0.08, goal_pos=goal, **ok)  # 0.14 m
    assert placed["obj_at_goal"].item() and placed["success"].item()
    far = C.place_checks(is_grasped=no, obj_pos=goal + 0.09, goal_pos=goal, **ok)  # 0.156 m
    assert not far["obj_at_goal"].item() and not far["success"].item()
    assert not C.place_checks(is_grasped=yes, obj_pos=goal, goal_pos=goal, **ok)["success"].item()
    bent = REST.clone()
    bent[0, 3] -= 0.05  # torso 5 cm down: Pick tolerates it, Place allows 1 cm
    assert C.robot_at_rest(bent, grasping=True, cfg=C.PICK).item()
    assert not C.robot_at_rest(bent, grasping=False, cfg=C.PLACE).item()


def _put_in_hand(env) -> None:
    """Teleport the skill object into the gripper, as a top-down grasp leaves it."""
    sim = env.gym_env.unwrapped
    p, q = grasp_in_gripper(sim.skill.obj, sim.object_sets[0])
    rel = Pose.create_from_pq(
        p=torch.tensor(p, dtype=torch.float32), q=torch.tensor(q, dtype=torch.float32)
    )
    sim.target.set_pose(sim.agent.tcp.pose * rel)
    qpos = sim.agent.robot.get_qpos().clone()
    qpos[:, -2:] = held_finger_opening(sim.skill.obj, sim.object_sets[0])
    sim.agent.robot.set_qpos(qpos)


def _hold(env, hold, td, gripper: float, steps: int):
    for _ in range(steps):
        td = env.step(td.set("action", hold(env, gripper)))["next"]
        if bool(td["done"]):
            break
    return td


@pytest.mark.sim
@pytest.mark.parametrize("env_id", ["MiniHAB-PickApple-v0", "MiniHAB-PickBowl-v0"])
def test_pick_success_when_held_at_rest_and_not_when_dropped(
    minihab_env, hold, env_id: str
) -> None:
    env = minihab_env(env_id)
    td = env.reset(seed=2)
    _put_in_hand(env)
    td = _hold(env, hold, td, GRIPPER_CLOSE, 20)
    assert bool(td["success"]) and bool(td["terminated"])
    assert float(td["reward"]) == 1.0  # the normalized reward: 5 / 5 on success
    td = env.reset(seed=2)
    _put_in_hand(env)
    td = _hold(env, hold, td, GRIPPER_OPEN, 40)
    assert not bool(td["success"])
    assert bool(td["info", "obj_dropped"]) and bool(td["fail"])  # fell to the floor: episode over
    # not grasped: (nav + reach) / 5, from the simulator's poses
    sim = env.gym_env.unwrapped
    obj, tcp = sim.target.pose.p[0].tolist(), sim.agent.tcp.pose.p[0].tolist()
    d_xy = math.dist(sim.agent.base_link.pose.p[0, :2].tolist(), obj[:2])
    nav, reach = 1 - math.tanh(2 * max(d_xy - 0.6, 0.0)), 1 - math.tanh(5 * math.dist(tcp, obj))
    assert float(td["reward"]) == pytest.approx((nav + reach) / 5, abs=1e-5)


@pytest.mark.sim
def test_place_success_at_the_goal_and_not_elsewhere(minihab_env, hold) -> None:
    env = minihab_env("MiniHAB-PlaceApple-v0")
    sim = env.gym_env.unwrapped
    for where, expected in (("goal", True), ("table corner", False)):
        td = env.reset(seed=6)
        goal = sim.goal_pos[0].clone()
        if where != "goal":
            goal[:2] += torch.tensor([0.5, 0.0]) * (1 if goal[0] < 0.2 else -1)
            goal[2] = 0.75 + sim.object_sets[0].apple.radius
        sim.target.set_pose(Pose.create_from_pq(p=goal[None] + torch.tensor([0.0, 0.0, 0.005])))
        td = _hold(env, hold, td, GRIPPER_OPEN, 25)
        assert bool(td["success"]) is expected, where
        assert bool(td["info", "obj_at_goal"]) is expected
        assert float(td["reward"]) == (1.0 if expected else 0.0)  # success, or released elsewhere
        assert not bool(td["info", "is_grasped"])


# -- dense rewards on hand-built states ---------------------------------------------------------
# The docstrings' formula, written out here: c(d, k) = 1 - tanh(k d); nav = c(max(d_xy - r, 0), 2)
# with r = 0.6 m (0.8 m for a handle); reach / place / rest = c(distance, 5).
T1, TH = math.tanh(1.0), math.tanh(0.5)  # c(0.2 m, 5) = c(0.5 m, 2) = 1 - T1; c(0.1 m, 5) = 1 - TH


def _flags(n: int, **rows: list[int]) -> dict[str, torch.Tensor]:
    """Check dict ``(n,)`` bool: each keyword lists the rows where that check holds."""
    names = ("is_grasped", "robot_rest", "is_static", "success", "obj_at_goal", "articulation_open")
    out = {k: torch.zeros(n, dtype=torch.bool) for k in names}
    for k, idx in rows.items():
        out[k][idx] = True
    return out


def _at(*xyz: tuple[float, float, float]) -> torch.Tensor:
    return torch.tensor(xyz, dtype=torch.float32)


def test_pick_reward_stages_match_the_documented_formula() -> None:
    obj = _at(*[(1.1, 0.0, 0.8)] * 6)
    rest = _at(*[(0.0, 0.0, 1.25)] * 6)
    base = torch.tensor([[0.0, 0.0], [0.7, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.0, 0.0]])
    tcp = _at(
        (1.1, 0.2, 0.8),  # 0: 0.5 m beyond the 0.6 m stand-off, 0.2 m from the object
        (1.1, 0.0, 0.8),  # 1: within the stand-off, at the object
        (0.0, 0.0, 1.35),  # 2-5: 0.1 m from the end-effector rest position
        (0.0, 0.0, 1.35),
        (0.0, 0.0, 1.35),
        (0.0, 0.0, 1.35),
    )
    checks = _flags(6, is_grasped=[2, 3, 4, 5], robot_rest=[3, 4, 5], is_static=[4, 5], success=[5])
    got = C.pick_reward(checks, base, obj, tcp, rest)
    expected = [
        (1 - T1) + (1 - T1),  # not grasped: nav + reach
        1.0 + 1.0,
        3.0 + (1 - TH),  # grasped, arm not at rest
        3.0 + (1 - TH),  # at rest but moving: not settled
        3.0 + (1 - TH) + 1.0,  # grasped, at rest and static
        5.0,  # success
    ]
    torch.testing.assert_close(got, torch.tensor(expected))


def test_place_reward_stages_match_the_documented_formula() -> None:
    goal = _at(*[(1.1, 0.0, 0.8)] * 5)
    rest = _at(*[(0.0, 0.0, 1.25)] * 5)
    base = torch.zeros(5, 2)
    obj = _at((1.1, 0.0, 1.0), (1.1, 0.0, 0.8), (1.1, 0.0, 0.8), (2.0, 0.0, 0.8), (1.1, 0.0, 0.8))
    tcp = _at(*[(0.0, 0.0, 1.35)] * 5)
    checks = _flags(
        5, is_grasped=[0], obj_at_goal=[1, 2, 4], robot_rest=[2, 4], is_static=[2, 4], success=[4]
    )
    got = C.place_reward(checks, base, obj, goal, tcp, rest)
    expected = [
        (1 - T1) + (1 - T1),  # held: nav (0.5 m beyond 0.6 m) + place (0.2 m from the goal)
        3.0 + (1 - TH),  # released at the goal, arm not at rest
        3.0 + (1 - TH) + 1.0,  # released at the goal, settled
        0.0,  # released elsewhere
        5.0,
    ]
    torch.testing.assert_close(got, torch.tensor(expected))


def test_articulation_reward_stages_match_the_documented_formula() -> None:
    handle = _at(*[(1.3, 0.0, 0.9)] * 6)
    rest = _at(*[(0.0, 0.0, 1.25)] * 6)
    base = torch.tensor([[0.0, 0.0]] + [[0.6, 0.0]] * 5)  # row 0: 0.5 m beyond the 0.8 m stand-off
    tcp = _at(
        (1.3, 0.2, 0.9),  # 0.2 m from the handle
        (1.3, 0.0, 0.9),
        (1.3, 0.0, 0.9),
        (1.3, 0.0, 0.9),
        (0.0, 0.0, 1.35),  # 0.1 m from rest
        (0.0, 0.0, 1.35),
    )
    progress = torch.tensor([0.4, 0.4, 1.7, -0.3, 1.0, 1.0])
    checks = _flags(
        6,
        is_grasped=[1, 2],
        articulation_open=[4, 5],
        robot_rest=[4, 5],
        is_static=[4, 5],
        success=[5],
    )
    got = C.articulation_reward(checks, "articulation_open", progress, base, handle, tcp, rest)
    expected = [
        0.5 * ((1 - T1) + (1 - T1)) + 1.5 * 0.4,  # far, not holding, 40% of the way
        0.5 * 2.0 + 0.5 + 1.5 * 0.4,  # at the handle, holding it
        0.5 * 2.0 + 0.5 + 1.5,  # progress clamped to 1: at most 3
        0.5 * 2.0,  # progress clamped to 0 (moved the wrong way)
        3.0 + (1 - TH) + 1.0,  # past the threshold, settled
        5.0,
    ]
    torch.testing.assert_close(got, torch.tensor(expected))
    # the stage is read from ``done_key``: for Close the same rows are all still moving
    checks["articulation_closed"] = torch.zeros(6, dtype=torch.bool)
    closing = C.articulation_reward(
        checks, "articulation_closed", progress, base, handle, tcp, rest
    )
    reach = 1 - math.tanh(5 * math.dist((0.0, 0.0, 1.35), (1.3, 0.0, 0.9)))
    assert closing[4].item() == pytest.approx(0.5 * (1.0 + reach) + 1.5)  # nav 1: 0.7 m < 0.8 m
    assert closing[5].item() == 5.0
