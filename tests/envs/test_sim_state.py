"""Saving and restoring simulator states (mopa_rl.envs.sim_state), and the demonstrator twin that
plays out from them (mopa_rl.envs.minihab.twin)."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import step_mdp

from mopa_rl.envs import make_demonstrator, make_env
from mopa_rl.envs.minihab.twin import DemonstratorTwin
from mopa_rl.envs.sim_state import restore_state, save_state

PLACE = "MiniHAB-PlaceApple-v0"
OPEN = "MiniHAB-OpenDrawer-v0"
SEED = 1_000_000_007


def _drive(env, demonstrator, td, steps: int):
    """``steps`` demonstrator steps from ``td``; returns the next input and the observations."""
    seen = []
    for _ in range(steps):
        td = env.step(demonstrator(td))
        seen.append(td["next", "observation", "state"].clone())
        td = step_mdp(td)
    return td, seen


def test_a_restored_state_is_the_saved_one_with_its_bookkeeping() -> None:
    env = make_env(PLACE, obs_mode="state", max_episode_steps=60)
    other = make_env(PLACE, obs_mode="state", max_episode_steps=60)
    try:
        demonstrator = make_demonstrator(env)
        td, _ = _drive(env, demonstrator, env.reset(seed=SEED), 25)
        base = env.gym_env.unwrapped
        # A gentle drive touches nothing; give the running force a value a restore must carry.
        base.robot_cumulative_force[:] = 3.5
        state = save_state(env)
        other.reset(seed=SEED + 1)  # another episode first: the restore must rebuild the scene
        restored = restore_state(other, state)
        twin = other.gym_env.unwrapped
        assert other.episode_seeds == [SEED] and int(twin.elapsed_steps[0]) == 25
        # Joints and poses up to SAPIEN's rounding of a restored articulation.
        torch.testing.assert_close(
            restored["observation", "state"], td["observation", "state"], atol=1e-5, rtol=0
        )
        # Not physics: the running contact force and the grasp check (before any contact is
        # simulated again, the saved value decides: the apple is in the hand here).
        assert bool(base.is_grasped()[0]) and bool(twin.is_grasped()[0])
        torch.testing.assert_close(twin.robot_cumulative_force, base.robot_cumulative_force)
        assert float(twin.robot_cumulative_force[0]) == 3.5
    finally:
        env.close()
        other.close()


def _play_after(limit: int, driven: int, steps: int, until_done: bool = True):
    """The twin's play-out of ``steps`` from the state the demonstrator reaches after ``driven``
    OpenDrawer steps, in envs with time limit ``limit``."""
    env = make_env(OPEN, obs_mode="state", max_episode_steps=limit)
    twin = DemonstratorTwin(OPEN, max_episode_steps=limit)
    try:
        _drive(env, make_demonstrator(env), env.reset(seed=SEED), driven)
        return twin.play(save_state(env), steps=steps, until_done=until_done)
    finally:
        env.close()
        twin.close()


def test_the_time_limit_counts_from_the_saved_step() -> None:
    out = _play_after(limit=30, driven=20, steps=100)
    assert int(out.steps[0]) == 10 and not bool(out.success[0])
    assert out.actions.shape == (1, 10, 11)


def test_saving_and_playing_out_leave_the_driven_env_bit_for_bit_unchanged() -> None:
    """The twin is a second env: the learner's env goes on exactly as if nothing was simulated."""
    plain = make_env(PLACE, obs_mode="state")
    probed = make_env(PLACE, obs_mode="state")
    twin = DemonstratorTwin(PLACE, max_episode_steps=200)
    try:
        a, b = make_demonstrator(plain), make_demonstrator(probed)
        td_a, td_b = plain.reset(seed=SEED), probed.reset(seed=SEED)
        for _ in range(4):
            twin.play(save_state(probed), steps=4, until_done=False)
            td_a, seen_a = _drive(plain, a, td_a, 5)
            td_b, seen_b = _drive(probed, b, td_b, 5)
            assert all(torch.equal(x, y) for x, y in zip(seen_a, seen_b, strict=True))
    finally:
        for e in (plain, probed, twin):
            e.close()


def test_a_play_out_follows_the_demonstrators_own_continuation() -> None:
    """From its own state, the twin's demonstrator does what it does in the env it came from: the
    same outcome in the same number of steps, the next 4 actions (a chunk label) within the
    rounding a restore introduces."""
    env = make_env(OPEN, obs_mode="state")
    twin = DemonstratorTwin(OPEN, max_episode_steps=200)
    try:
        demonstrator = make_demonstrator(env)
        td, _ = _drive(env, demonstrator, env.reset(seed=SEED), 30)
        phase = demonstrator.phases()[0]
        out = twin.play(save_state(env), steps=200)
        actions, success = [], False
        for _ in range(200):
            td = demonstrator(td)
            actions.append(td["action"][0].clone())
            td = env.step(td)
            success = success or bool(td["next", "success"][0])
            if bool(td["next", "done"][0]):
                break
            td = step_mdp(td)
        assert bool(out.success[0]) == success is True
        assert int(out.steps[0]) == len(actions)
        torch.testing.assert_close(out.actions[0, :4], torch.stack(actions[:4]), atol=1e-3, rtol=0)
        assert out.phase == [phase]
    finally:
        env.close()
        twin.close()


def test_a_play_out_pads_an_ended_episode_with_its_last_action() -> None:
    out = _play_after(limit=12, driven=10, steps=5, until_done=False)
    assert out.actions.shape == (1, 5, 11) and int(out.steps[0]) == 2
    assert torch.equal(out.actions[0, 2], out.actions[0, 1])
    assert torch.equal(out.actions[0, 4], out.actions[0, 1])


def test_bad_restores_and_play_outs_are_refused() -> None:
    env = make_env(OPEN, obs_mode="state")
    twin = DemonstratorTwin(PLACE)
    try:
        env.reset(seed=SEED)
        state = save_state(env)
        with pytest.raises(
            ValueError, match=r"MiniHAB-OpenDrawer-v0.*into 'MiniHAB-PlaceApple-v0'"
        ):
            twin.play(state, steps=3)
        with pytest.raises(ValueError, match="at least one step"):
            DemonstratorTwin.play(twin, state, steps=0)
    finally:
        env.close()
        twin.close()
