"""ManiSkillEnv: specs, rollouts, seeding, the 11 -> 13 action mapping and refused actions."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs.utils import check_env_specs

from mopa_rl import keys
from mopa_rl.embodiment import FETCH
from mopa_rl.envs import ManiSkillEnv

pytestmark = pytest.mark.sim


def _qpos(env: ManiSkillEnv) -> torch.Tensor:
    """Full 15-D Fetch qpos [x, y, yaw, torso, head_pan, shoulder_pan, head_tilt, ...]."""
    return env.gym_env.unwrapped.agent.robot.get_qpos()[0].clone()


def _elapsed(env: ManiSkillEnv) -> int:
    return int(env.gym_env.unwrapped.elapsed_steps[0])


def test_state_specs_pass_torchrl_check(state_env: ManiSkillEnv) -> None:
    check_env_specs(state_env)
    spec = state_env.observation_spec
    assert state_env.batch_size == (1,)
    assert spec[keys.STATE_KEY].shape == (1, state_env.state_layout.dim)
    assert state_env.action_spec.shape == (1, 11)
    assert (
        state_env.action_spec.space.low.min() == -1 and state_env.action_spec.space.high.max() == 1
    )
    assert ("observation", "image") not in spec.keys(True)
    for key in ("success", "fail", ("info", "is_grasped"), "episode_seed", "language_instruction"):
        assert key in spec.keys(True), key


def test_state_layout_drops_fetch_virtual_base_joints(state_env: ManiSkillEnv) -> None:
    layout = state_env.state_layout
    assert layout.kind == "flat"  # PickCube exposes no MS-HAB fields
    assert layout.slice("agent/qpos") == slice(0, 12)
    assert layout.slice("agent/qvel") == slice(12, 24)
    td = state_env.reset()
    full = _qpos(state_env)
    torch.testing.assert_close(td[keys.STATE_KEY][0, :12], full[3:])


def test_rollout_truncates_at_time_limit_and_resets_with_a_new_seed(
    state_env: ManiSkillEnv,
) -> None:
    steps = state_env.max_episode_steps
    assert steps == 50
    state_env.set_seed(3)
    roll = state_env.rollout(steps + 5, break_when_any_done=False)
    assert roll.batch_size == (1, steps + 5)
    truncated = roll["next", "truncated"][0, :, 0]
    assert truncated.nonzero().flatten().tolist() == [steps - 1]
    assert torch.equal(roll["next", "done"], roll["next", "terminated"] | roll["next", "truncated"])
    seeds = roll["episode_seed"][0]
    assert (seeds[:steps] == seeds[0]).all() and (seeds[steps:] != seeds[0]).all()
    assert roll["next", "reward"].dtype == torch.float32 and roll["next", "reward"].shape == (
        1,
        steps + 5,
        1,
    )


def test_same_seed_same_episodes_and_episode_seed_replays(state_env: ManiSkillEnv) -> None:
    actions = torch.rand(20, 1, 11, generator=torch.Generator().manual_seed(0)) * 2 - 1

    def run(seed: int | None = None, episode_seed: int | None = None) -> TensorDict:
        if seed is not None:
            state_env.set_seed(seed)
        td = state_env.reset(seed=episode_seed)
        states = [td[keys.STATE_KEY].clone()]
        for a in actions:
            td = state_env.step(td.set("action", a))["next"]
            states.append(td[keys.STATE_KEY].clone())
        return torch.stack(states), int(td["episode_seed"][0])

    a, seed_a = run(seed=7)
    b, seed_b = run(seed=7)
    c, _ = run(seed=8)
    assert seed_a == seed_b
    assert torch.equal(a, b)
    assert not torch.allclose(a, c)
    d, seed_d = run(episode_seed=seed_a)  # replay the episode from its recorded seed alone
    assert seed_d == seed_a
    torch.testing.assert_close(a, d)


def test_whole_body_action_reaches_the_controller_as_13d(state_env: ManiSkillEnv) -> None:
    seen: list[torch.Tensor] = []
    gym_env = state_env.gym_env
    step = gym_env.step

    def spy(action: torch.Tensor):
        seen.append(action.clone())
        return step(action)

    gym_env.step = spy
    try:
        td = state_env.reset()
        a = torch.linspace(-1.5, 1.5, 11).unsqueeze(0)  # out-of-range entries are clipped
        state_env.step(td.set("action", a))
    finally:
        del gym_env.step
    assert len(seen) == 1 and seen[0].shape == (1, 13)
    torch.testing.assert_close(seen[0], FETCH.to_robot_action(a.clamp(-1, 1)))


def test_torso_and_base_move_while_the_head_stays_still(state_env: ManiSkillEnv) -> None:
    td = state_env.reset()
    q0 = _qpos(state_env)
    a = torch.zeros(1, 11)
    a[0, 8] = -1.0  # torso down (Fetch starts with the torso at its upper limit)
    a[0, 9] = -1.0  # base backward (PickCube's table stands in front of the robot)
    for _ in range(10):
        td = state_env.step(td.set("action", a))["next"]
    q1 = _qpos(state_env)
    assert q0[3] - q1[3] > 0.02, "torso did not move"
    assert torch.linalg.norm(q1[:2] - q0[:2]) > 0.05, "base did not drive"
    assert abs(q1[4] - q0[4]) < 1e-2 and abs(q1[6] - q0[6]) < 1e-2, "head moved"


@pytest.mark.parametrize(
    "action, error, match",
    [
        (torch.zeros(1, 13), ValueError, r"shape \(1, 13\), expected \(1, 11\)"),
        (torch.zeros(1, 11, dtype=torch.int64), TypeError, "floating point"),
        (torch.full((1, 11), float("nan")), ValueError, "NaN/inf"),
        (
            torch.tensor([[0.0] * 10 + [float("inf")]]),
            ValueError,
            r"NaN/inf at \(env, dim\) \[\[0, 10\]\]",
        ),
    ],
)
def test_bad_actions_are_refused_before_stepping(
    state_env: ManiSkillEnv, action: torch.Tensor, error: type, match: str
) -> None:
    td = state_env.reset()
    before = _elapsed(state_env), _qpos(state_env)
    with pytest.raises(error, match=match):
        state_env.step(td.set("action", action))
    assert _elapsed(state_env) == before[0]
    assert torch.equal(_qpos(state_env), before[1])


def test_missing_action_is_refused(state_env: ManiSkillEnv) -> None:
    td = state_env.reset()
    with pytest.raises(KeyError, match="no 'action' entry"):
        state_env.step(td.exclude("action"))


def test_bad_reset_seeds_are_refused(state_env: ManiSkillEnv) -> None:
    with pytest.raises(ValueError, match=r"\[0, 2\*\*31\)"):
        state_env.reset(seed=-1)
    with pytest.raises(ValueError, match=r"got 2 seed\(s\) for 1 sub-env"):
        state_env.reset(seed=[1, 2])


def test_previous_episode_seed_in_the_reset_input_does_not_replay(state_env: ManiSkillEnv) -> None:
    """TorchRL's batched envs hand the last step's data to reset: it must start a new episode."""
    td = state_env.reset()
    old = td["episode_seed"].clone()
    td = state_env.reset(td.set("_reset", torch.ones(1, 1, dtype=torch.bool)))
    assert td["episode_seed"] != old


@pytest.mark.render
def test_rgbd_specs_and_camera_frames(rgb_env: ManiSkillEnv) -> None:
    check_env_specs(rgb_env)
    td = rgb_env.reset()
    head, hand = td[keys.image_key("fetch_head")], td[keys.image_key("fetch_hand")]
    assert head.shape == hand.shape == (1, 3, 128, 128) and head.dtype == torch.uint8
    assert head.float().std() > 5 and hand.float().std() > 1, "frames look blank"
    assert not torch.equal(head, hand)
    depth = td[keys.depth_key("fetch_head")]
    assert depth.shape == (1, 1, 128, 128) and depth.dtype == torch.int16 and depth.max() > 0
    assert "base_camera" not in td["observation", "image"]  # only the embodiment's cameras
    assert td["language_instruction"] == "complete the task: pick cube"


def test_seed_range_bounds_the_drawn_episode_seeds() -> None:
    from mopa_rl.envs import make_env

    env = make_env(
        "PickCube-v1", obs_mode="state", seed=0, seed_range=(1_100_000_000, 1_100_000_010)
    )
    try:
        seeds = {int(env.reset()["episode_seed"]) for _ in range(12)}
    finally:
        env.close()
    assert seeds <= set(range(1_100_000_000, 1_100_000_010)) and len(seeds) > 1
    with pytest.raises(ValueError, match="seed_range must satisfy"):
        make_env("PickCube-v1", obs_mode="state", seed_range=(5, 5))


def test_freeze_gc_keeps_built_objects_out_of_the_collector_until_the_last_env_closes() -> None:
    import gc

    from mopa_rl.envs import make_env

    assert gc.get_freeze_count() == 0  # off by default: no env built so far froze anything
    first = make_env("PickCube-v1", obs_mode="state", seed=0, freeze_gc=True)
    try:
        frozen = gc.get_freeze_count()
        assert frozen > 1000  # torch, SAPIEN and ManiSkill objects, the env's own included
        second = make_env("PickCube-v1", obs_mode="state", seed=1, freeze_gc=True)
        assert gc.get_freeze_count() > frozen
        second.close()
        assert gc.get_freeze_count() > 0  # `first` is open: its objects stay frozen
        td = first.rollout(3)  # the env works as without the option
        assert td["next", "observation", "state"].shape == (1, 3, first.state_layout.dim)
    finally:
        first.close()
    assert gc.get_freeze_count() == 0
    first.close(raise_if_closed=False)  # closing twice does not release another env's freeze
    assert gc.get_freeze_count() == 0
