"""Open Fridge / Open Drawer / Close Drawer: MS-HAB's joint thresholds, the starting state, the
handle in the observation, furniture-like joints, and a demonstrator that pulls with the base."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from mopa_rl.envs import make_demonstrator
from mopa_rl.envs.minihab import checks as C
from mopa_rl.envs.minihab.episode import CLOSE_START_OPEN

from .conftest import in_base_frame

REST = torch.tensor([[0.0, 0.0, 0.0, *C.REST_QPOS, 0.02, 0.02]])


def _args(grasped: bool = False) -> dict[str, torch.Tensor]:
    tcp = torch.tensor([[1.0, 1.0, 1.25]])
    return dict(
        is_grasped=torch.tensor([grasped]),
        tcp_pos=tcp,
        ee_rest_pos=tcp + 0.01,
        qpos=REST,
        qvel=torch.zeros(1, 15),
        cumulative_force=torch.tensor([10.0]),
        cfg=C.PICK,
    )


def test_articulation_checks_use_the_joint_fraction_and_the_rest_checks() -> None:
    fraction = torch.tensor([0.2, 0.5, 1.0]).new_tensor
    limits = torch.tensor([[0.0, 0.4], [0.0, 0.4], [0.0, 1.5]])
    assert torch.allclose(
        C.joint_fraction(torch.tensor([0.08, 0.2, 1.5]), limits), fraction([0.2, 0.5, 1.0])
    )

    def open_(f: float, threshold: float, **kw) -> dict[str, torch.Tensor]:
        return C.articulation_checks("open", torch.tensor([f]), threshold, **{**_args(), **kw})

    assert open_(0.91, 0.9)["success"].item() and open_(0.91, 0.9)["articulation_open"].item()
    assert not open_(0.89, 0.9)["success"].item()
    assert open_(0.76, 0.75)["success"].item() and not open_(0.74, 0.75)["success"].item()
    # Joint far enough but the arm still out (end effector 10 cm from rest): no success.
    out = open_(0.95, 0.9, ee_rest_pos=torch.tensor([[1.0, 1.0, 1.35]]))
    assert out["articulation_open"].item() and not out["success"].item()
    moving = torch.zeros(1, 15)
    moving[0, 5] = 0.5
    assert not open_(0.95, 0.9, qvel=moving)["success"].item()
    close = C.articulation_checks("close", torch.tensor([0.005]), 0.01, **_args(grasped=True))
    assert close["articulation_closed"].item() and close["success"].item()  # grasp not required
    assert not C.articulation_checks("close", torch.tensor([0.02]), 0.01, **_args())["success"]
    with pytest.raises(ValueError, match="'open' or 'close'"):
        C.articulation_checks("pull", torch.tensor([0.5]), 0.5, **_args())


def _settle(env, hold, td, steps: int = 20):
    for _ in range(steps):
        td = env.step(td.set("action", hold(env)))["next"]
        if bool(td["done"]):
            break
    return td


@pytest.mark.sim
@pytest.mark.parametrize(
    ("env_id", "fractions"),
    [
        ("MiniHAB-OpenDrawer-v0", {0.95: True, 0.8: False}),
        ("MiniHAB-OpenFridge-v0", {0.8: True, 0.7: False}),
        ("MiniHAB-CloseDrawer-v0", {0.0: True, 0.05: False}),
    ],
)
def test_success_follows_the_joint_with_the_robot_at_rest(
    minihab_env, hold, env_id: str, fractions: dict[float, bool]
) -> None:
    env = minihab_env(env_id)
    sim = env.gym_env.unwrapped
    for fraction, expected in fractions.items():
        td = env.reset(seed=3)
        # MS-HAB's starts stand in front of the furniture, where the door would swing into the
        # robot: park the base on the open floor first (the arm settles to rest below).
        qpos = sim.agent.robot.get_qpos().clone()
        qpos[0, :3] = torch.tensor([0.3, 0.8, np.pi / 2])
        sim.agent.robot.set_qpos(qpos)
        lo, hi = sim.furniture.limits()[0].tolist()
        sim.furniture.set_qpos(torch.tensor([0]), torch.tensor([lo + fraction * (hi - lo)]))
        td = _settle(env, hold, td)
        assert bool(td["success"]) is expected, (env_id, fraction)
        assert abs(float(td["info", "articulation_fraction"]) - fraction) < 0.02
        key = "articulation_closed" if "Close" in env_id else "articulation_open"
        assert bool(td["info", key]) is expected


@pytest.mark.sim
def test_close_drawer_starts_open_and_open_skills_start_closed(minihab_env) -> None:
    for env_id in ("MiniHAB-CloseDrawer-v0", "MiniHAB-OpenDrawer-v0", "MiniHAB-OpenFridge-v0"):
        sim = minihab_env(env_id).gym_env.unwrapped
        for seed in range(4):
            minihab_env(env_id).reset(seed=seed)
            lo, hi = sim.furniture.limits()[0].tolist()
            frac = (float(sim.furniture.qpos()[0]) - lo) / (hi - lo)
            if "Close" in env_id:
                assert CLOSE_START_OPEN[0] - 1e-3 <= frac <= CLOSE_START_OPEN[1] + 1e-3
            else:
                assert abs(frac) < 1e-3


@pytest.mark.sim
@pytest.mark.parametrize("env_id", ["MiniHAB-OpenDrawer-v0", "MiniHAB-OpenFridge-v0"])
def test_observation_holds_the_handle_pose_which_moves_with_the_joint(
    minihab_env, env_id: str
) -> None:
    env = minihab_env(env_id)
    sim = env.gym_env.unwrapped
    env.reset(seed=5)
    closed = sim._get_obs_extra(sim.get_info())["obj_pose_wrt_base"][0, :3]
    assert torch.allclose(closed, in_base_frame(sim, sim.furniture.handle_pose().p[0]), atol=1e-5)
    lo, hi = sim.furniture.limits()[0].tolist()
    sim.furniture.set_qpos(torch.tensor([0]), torch.tensor([lo + 0.5 * (hi - lo)]))
    extra = sim._get_obs_extra(sim.get_info())
    opened = extra["obj_pose_wrt_base"][0, :3]
    moved = float(torch.linalg.norm(opened - closed))
    if "Drawer" in env_id:  # a prismatic joint: the handle slides by half the range
        assert moved == pytest.approx(0.5 * (hi - lo), abs=1e-4)
    else:
        assert moved > 0.1  # the handle swung with the door
    expected = in_base_frame(sim, sim.furniture.handle_pose().p[0])
    assert torch.allclose(opened, expected, atol=1e-5)
    assert torch.allclose(extra["goal_pos_wrt_base"][0], expected, atol=1e-5)


@pytest.mark.sim
def test_drawer_joint_is_damped_like_furniture(minihab_env, hold) -> None:
    env = minihab_env("MiniHAB-OpenDrawer-v0")
    sim = env.gym_env.unwrapped
    td = env.reset(seed=1)
    sim.furniture.set_qpos(torch.tensor([0]), torch.tensor([0.2]))
    qvel = sim.furniture.articulation.get_qvel().clone()
    qvel[:, 0] = -0.5  # shoved closed at 0.5 m/s
    sim.furniture.articulation.set_qvel(qvel)
    td = _settle(env, hold, td, steps=10)
    q = float(sim.furniture.qpos()[0])
    assert 0.05 < q < 0.2  # it moved, but damping stopped it well short of slamming shut
    assert abs(float(sim.furniture.qvel()[0])) < 0.05


@pytest.mark.sim
def test_drawer_demonstrator_drives_backwards_while_holding_the_handle(minihab_env) -> None:
    env = minihab_env("MiniHAB-OpenDrawer-v0")
    sim = env.gym_env.unwrapped
    demonstrator = make_demonstrator(env)
    td = env.reset(seed=0)
    pulls: list[np.ndarray] = []
    for _ in range(env.max_episode_steps):
        q_before = float(sim.furniture.qpos()[0])
        td = env.step(demonstrator(td))["next"]
        if bool(td["info", "is_grasped"]) and float(sim.furniture.qpos()[0]) > q_before + 1e-3:
            pulls.append(sim.agent.base_link.pose.p[0, :2].numpy().copy())
        if bool(td["done"]):
            break
    assert bool(td["success"])
    # The drawer opens towards -y: while it is pulled, the base backs away from the counter.
    assert len(pulls) > 5 and pulls[0][1] - pulls[-1][1] > 0.15
