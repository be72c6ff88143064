"""MS-HAB success/fail checks: unit behaviour, and detection on scripted successes and failures."""

from __future__ import annotations

import pytest
import torch
from mani_skill.utils.structs import Pose

from mopa_rl.envs.minihab import checks as C
from mopa_rl.envs.minihab.experts_arm import GRIPPER_CLOSE, GRIPPER_OPEN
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
    td = env.reset(seed=2)
    _put_in_hand(env)
    td = _hold(env, hold, td, GRIPPER_OPEN, 40)
    assert not bool(td["success"])
    assert bool(td["info", "obj_dropped"]) and bool(td["fail"])  # fell to the floor: episode over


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
        assert not bool(td["info", "is_grasped"])
