"""The MiniHAB skill envs through make_env: specs, observation layout, seeding, Place's start."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from mani_skill.utils.structs.pose import vectorize_pose
from torchrl.envs.utils import check_env_specs

from mopa_rl import keys
from mopa_rl.envs import make_env
from mopa_rl.envs.minihab import SKILLS, SUITES

from .conftest import in_base_frame

pytestmark = pytest.mark.sim

SETTABLE = SUITES["MiniHAB-SetTable"]
CHECKS = {"is_grasped", "ee_rest", "robot_rest", "is_static", "cumulative_force_within_limit"}


@pytest.mark.parametrize("env_id", SETTABLE)
def test_skill_resets_steps_and_passes_check_env_specs(minihab_env, env_id: str) -> None:
    env = minihab_env(env_id)
    check_env_specs(env)
    td = env.reset(seed=3)
    assert env.max_episode_steps == 200
    assert td["language_instruction"] == SKILLS[env_id].instruction
    layout = env.state_layout
    assert layout.kind == "mshab" and layout.dim == 42
    full_qpos = env.gym_env.unwrapped.agent.robot.get_qpos()[0]
    torch.testing.assert_close(td[keys.STATE_KEY][0, layout.slice("agent/qpos")], full_qpos[3:])
    expected = CHECKS | ({"obj_at_goal"} if SKILLS[env_id].verb == "place" else set())
    assert expected <= set(td["info"].keys())
    gen = torch.Generator().manual_seed(0)
    for _ in range(5):
        action = torch.rand(1, 11, generator=gen) * 2 - 1
        td = env.step(td.set("action", action))["next"]
        assert 0.0 <= float(td["reward"]) <= 1.0  # normalized dense reward


@pytest.mark.parametrize("env_id", ["MiniHAB-PickBowl-v0", "MiniHAB-PlaceApple-v0"])
def test_object_and_goal_are_given_in_the_base_frame(minihab_env, env_id: str) -> None:
    env = minihab_env(env_id)
    td = env.reset(seed=11)
    sim = env.gym_env.unwrapped
    state, layout = td[keys.STATE_KEY][0], env.state_layout
    base = sim.agent.base_link.pose
    obj = in_base_frame(sim, sim.target.pose.p[0])
    torch.testing.assert_close(state[layout.slice("extra/obj_pose_wrt_base")][:3], obj)
    goal = state[layout.slice("extra/goal_pos_wrt_base")]
    if SKILLS[env_id].verb == "pick":
        assert torch.count_nonzero(goal) == 0  # MS-HAB's Pick has no goal position
    else:
        world = base.p[0] + torch.as_tensor(
            _rotate_z(goal.numpy(), float(sim.agent.robot.get_qpos()[0, 2]))
        )
        torch.testing.assert_close(world.float(), sim.goal_pos[0], atol=1e-4, rtol=0)


def _rotate_z(v: np.ndarray, yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([c * v[0] - s * v[1], s * v[0] + c * v[1], v[2]])


def test_seeded_reset_replays_an_episode_and_seeds_differ(minihab_env) -> None:
    env = minihab_env("MiniHAB-PickApple-v0")
    actions = torch.rand(25, 1, 11, generator=torch.Generator().manual_seed(1)) * 2 - 1

    def run(seed: int) -> torch.Tensor:
        td = env.reset(seed=seed)
        states = [td[keys.STATE_KEY].clone()]
        for a in actions:
            td = env.step(td.set("action", a))["next"]
            states.append(td[keys.STATE_KEY].clone())
        return torch.cat(states)

    first, again = run(21), run(21)
    assert torch.equal(first, again)
    assert not torch.equal(first[0], run(22)[0])
    sim = env.gym_env.unwrapped
    env.reset(seed=21)
    pick_start = sim.layouts[0].robot.copy()
    other = minihab_env("MiniHAB-PickBowl-v0")
    other.reset(seed=21)  # same seed, other skill: an unrelated episode
    assert not np.allclose(pick_start, other.gym_env.unwrapped.layouts[0].robot)


@pytest.mark.parametrize("env_id", ["MiniHAB-PlaceApple-v0", "MiniHAB-PlaceBowl-v0"])
def test_place_starts_with_the_object_held_at_rest(minihab_env, hold, env_id: str) -> None:
    env = minihab_env(env_id)
    td = env.reset(seed=4)
    sim = env.gym_env.unwrapped
    assert bool(td["info", "is_grasped"]) and bool(td["info", "robot_rest"])
    for _ in range(8):
        td = env.step(td.set("action", hold(env)))["next"]
    assert bool(td["info", "is_grasped"]), "the squeezed object must stay in the hand"
    assert torch.linalg.norm(sim.target.pose.p - sim.agent.tcp.pose.p) < 0.16
    assert bool(td["info", "ee_rest"]) and not bool(td["fail"])


def _same(a: object, b: object, where: str) -> None:
    """Bit-equal nested dicts of tensors (observations, infos)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], f"{where}/{k}")
    else:
        assert torch.equal(torch.as_tensor(a), torch.as_tensor(b)), where


@pytest.mark.parametrize(
    "env_id", ["MiniHAB-PickApple-v0", "MiniHAB-PlaceBowl-v0", "MiniHAB-OpenDrawer-v0"]
)
def test_poses_read_once_per_step_equal_fresh_reads(minihab_env, env_id: str) -> None:
    """A step or reset reads each pose once for its info, observation and reward: all three
    must be bit-equal to what fresh reads of the same state give (called between steps, where
    nothing is remembered), and a pose changed between steps must show at once."""
    env = minihab_env(env_id)
    gym_env, sim = env.gym_env, env.gym_env.unwrapped
    gen = torch.Generator().manual_seed(3)
    obs, info = gym_env.reset(seed=7)
    _same(obs, sim.get_obs(), "reset obs")
    for t in range(25):
        action = env.embodiment.to_robot_action(torch.rand(1, 11, generator=gen) * 2 - 1)
        obs, reward, _, _, info = gym_env.step(action)
        fresh_info = sim.get_info()
        fresh_obs = sim.get_obs(fresh_info)
        _same(obs, fresh_obs, f"step {t} obs")
        _same({k: info[k] for k in fresh_info}, fresh_info, f"step {t} info")
        assert torch.equal(reward, sim.get_reward(fresh_obs, action, fresh_info)), t
        # And against ManiSkill's own reads (nothing of ours in between): not a stale pose.
        direct = vectorize_pose(sim.agent.base_link.pose.inv() * sim.agent.tcp.pose)
        assert torch.equal(obs["extra"]["tcp_pose_wrt_base"], direct), t
    before = sim.ee_rest_world_pos()
    qpos = sim.agent.robot.get_qpos().clone()
    qpos[:, 0] += 0.3  # the base's virtual x joint: the robot moves 0.3 m along world x
    sim.agent.robot.set_qpos(qpos)
    torch.testing.assert_close(sim.ee_rest_world_pos() - before, torch.tensor([[0.3, 0.0, 0.0]]))


@pytest.mark.render
def test_rgb_cameras_are_128px_and_specs_hold() -> None:
    env = make_env("MiniHAB-PlaceBowl-v0", obs_mode="rgb", sim_backend="cpu")
    try:
        check_env_specs(env)
        td = env.reset(seed=0)
        for cam in ("fetch_head", "fetch_hand"):
            img = td[keys.image_key(cam)]
            assert img.shape == (1, 3, 128, 128) and img.dtype == torch.uint8
            assert img.float().std() > 5  # an actual picture, not a blank frame
    finally:
        env.close()
