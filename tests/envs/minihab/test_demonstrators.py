"""The privileged scripted demonstrators: success on fixed seeds, recovery from another policy's
states, API."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import torch
from tensordict.nn import TensorDictModuleBase

from mopa_rl.envs import make_demonstrator
from mopa_rl.envs.minihab import SUITES

SETTABLE = SUITES["MiniHAB-SetTable"]
#: Seeds 0-3 the demonstrator fails, per skill. With MS-HAB's spawn procedure it succeeds on all 28
#: (in 82-161 steps; 97-100% over 100 held-out seeds, scripts/bench/minihab.py).
KNOWN_MISSES: dict[str, set[int]] = {}


def _episode(
    env, demonstrator, seed: int, noisy_steps: int = 0, sigma: float = 0.0
) -> tuple[bool, int]:
    """Demonstrator episode; the first ``noisy_steps`` actions come from a perturbed (other)
    policy."""
    gen = torch.Generator().manual_seed(seed)
    td = env.reset(seed=seed)
    for t in range(env.max_episode_steps):
        td = demonstrator(td)
        if t < noisy_steps:
            td["action"] = (td["action"] + sigma * torch.randn(1, 11, generator=gen)).clamp(-1, 1)
        td = env.step(td)["next"]
        if bool(td["done"]):
            return bool(td["success"]), t + 1
    return False, env.max_episode_steps


@pytest.mark.sim
@pytest.mark.parametrize("env_id", SETTABLE)
def test_demonstrator_succeeds_on_fixed_seeds(minihab_env, env_id: str) -> None:
    env = minihab_env(env_id)
    demonstrator = make_demonstrator(env)
    # Each seed's outcome is pinned: a new miss and a miss that went away both fail.
    outcomes = {seed: _episode(env, demonstrator, seed) for seed in range(4)}
    missed = {seed for seed, (ok, _) in outcomes.items() if not ok}
    assert missed == KNOWN_MISSES.get(env_id, set()), f"{env_id}: (success, steps) {outcomes}"


@pytest.mark.sim
@pytest.mark.parametrize("env_id", SETTABLE)
def test_demonstrator_labels_states_another_policy_led_to(minihab_env, env_id: str) -> None:
    """DAgger: 40 steps of a noisy policy, then the demonstrator takes over from wherever it is."""
    env = minihab_env(env_id)
    ok, steps = _episode(env, make_demonstrator(env), seed=5, noisy_steps=40, sigma=0.3)
    assert ok, f"{env_id}: no recovery in {steps} steps"


@pytest.mark.sim
def test_demonstrator_is_a_stateless_tensordict_module(minihab_env) -> None:
    env = minihab_env("MiniHAB-PlaceBowl-v0")
    demonstrator = make_demonstrator(env)
    assert isinstance(demonstrator, TensorDictModuleBase) and demonstrator.out_keys == ["action"]
    td = env.reset(seed=9)
    first = demonstrator(td.clone())["action"]
    assert first.shape == (1, 11) and first.dtype == torch.float32
    assert first.abs().max() <= 1.0
    torch.testing.assert_close(demonstrator(td.clone())["action"], first)  # no hidden memory
    with pytest.raises(ValueError, match="batch size"):
        demonstrator(td.reshape(-1).expand(2).clone())


def test_make_demonstrator_refuses_other_envs() -> None:
    stub = SimpleNamespace(gym_env=SimpleNamespace(unwrapped=object()))
    with pytest.raises(TypeError, match="MiniHAB"):
        make_demonstrator(stub)


@pytest.mark.sim
def test_demonstrator_label_transform_labels_every_state(minihab_env) -> None:
    from torchrl.envs import TransformedEnv
    from torchrl.envs.utils import check_env_specs

    from mopa_rl.envs.minihab import DEMONSTRATOR_ACTION_KEY, DemonstratorLabel

    base = minihab_env("MiniHAB-PickApple-v0")
    env = TransformedEnv(base, DemonstratorLabel())
    check_env_specs(env)
    demonstrator = make_demonstrator(base)
    td = env.reset(seed=3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(3):
        torch.testing.assert_close(td[DEMONSTRATOR_ACTION_KEY], demonstrator.actions())
        td = env.step(td.set("action", torch.rand(1, 11, generator=gen) * 2 - 1))["next"]
    torch.testing.assert_close(td[DEMONSTRATOR_ACTION_KEY], demonstrator.actions())


def _park_beside_stand_pose(env, lateral: float, seed: int = 3):
    """Reset, then put the base at the Pick stand pose shifted ``lateral`` metres sideways (as a
    learner's base may stop); returns the reset tensordict (the demonstrators read the
    simulator)."""
    import numpy as np

    from mopa_rl.envs.minihab.demonstrators.state import snapshot
    from mopa_rl.envs.minihab.layout import fixture_under, nearest_access, stand_pose

    td = env.reset(seed=seed)
    sim = env.gym_env.unwrapped
    s = snapshot(sim, 0)
    fixture = fixture_under(s.obj_pos[:2], s.obj_pos[2] - s.objects.apple.bottom_offset)
    stand = stand_pose(s.obj_pos[:2], fixture, nearest_access(fixture, s.obj_pos[:2]))
    side = np.array([-np.sin(stand[2]), np.cos(stand[2])])
    q = sim.agent.robot.get_qpos().clone()
    q[0, :3] = torch.tensor([*(stand[:2] + lateral * side), stand[2]], dtype=q.dtype)
    sim.agent.robot.set_qpos(q)
    return td


def _run(env, demonstrator, td, steps: int = 160) -> tuple[bool, int]:
    for t in range(steps):
        td = env.step(demonstrator(td))["next"]
        if bool(td["done"]):
            return bool(td["success"]), t + 1
    return False, steps


@pytest.mark.sim
def test_coach_works_from_a_base_parked_beside_the_stand_pose(minihab_env) -> None:
    """DAgger's labeller: 9-11 cm to the side, the exact demonstrator backs up to re-enter (a
    manoeuvre the demos never show; at 11 cm it runs out of time), the coach grasps from where it
    is."""
    from mopa_rl.envs.minihab.demonstrators.state import snapshot

    env = minihab_env("MiniHAB-PickApple-v0")
    exact, coach = make_demonstrator(env), make_demonstrator(env, coach=True)
    for lateral in (0.09, -0.11):
        td = _park_beside_stand_pose(env, lateral)
        s = snapshot(env.gym_env.unwrapped, 0)
        backs_up = exact.policy.decide(s)
        assert backs_up.phase == "drive" and backs_up.base[0] < 0, backs_up
        works = coach.policy.decide(s)
        assert works.base == (0.0, 0.0) and works.phase not in ("turn", "drive"), works
        ok, steps = _run(env, coach, td)
        assert ok, f"coach at {lateral:+.2f} m: no success in {steps} steps"
    # Where the exact demonstrator stands anyway (on its own route), the two agree.
    td = _park_beside_stand_pose(env, 0.03)
    s = snapshot(env.gym_env.unwrapped, 0)
    assert exact.policy.decide(s).phase == coach.policy.decide(s).phase
    torch.testing.assert_close(coach.actions(), exact.actions())


@pytest.mark.sim
def test_collector_envs_label_with_the_coach_when_asked() -> None:
    """DaggerConfig.coach -> make_collector -> EnvFactory -> DemonstratorLabel: the worker env
    labels a parked-beside state with the coach's action, not the exact demonstrator's back-up."""
    from mopa_rl.envs.minihab import DEMONSTRATOR_ACTION_KEY
    from mopa_rl.online.collection import EnvFactory

    for coach in (False, True):
        env = EnvFactory("MiniHAB-PickApple-v0", seed=0, obs_mode="state", coach=coach)()
        base = env.base_env
        td = _park_beside_stand_pose(base, 0.09)
        label = env.transform[-1]._label(td)[DEMONSTRATOR_ACTION_KEY]  # what reset/step write
        torch.testing.assert_close(label, make_demonstrator(base, coach=coach).actions())
        assert (label[0, 9] < 0) != coach  # the exact demonstrator backs up, the coach does not
        env.close()


def _unicycle(base: np.ndarray, stand: np.ndarray, cfg, steps: int) -> int | None:
    """Drive a kinematic base (speeds reach the command with a lag of a few steps, as Fetch's)
    with :func:`drive_to`; the step it arrives at, or ``None``."""
    from mopa_rl.envs.minihab.demonstrators.nav import drive_to

    pose, v, w = np.array(base, dtype=np.float64), 0.0, 0.0
    for t in range(steps):
        cmd = drive_to(pose, stand, cfg)
        if cmd.arrived:
            return t
        v += 0.4 * (cmd.forward * cfg.v_full_scale - v)
        w += 0.4 * (cmd.yaw * cfg.w_full_scale - w)
        pose += 0.05 * np.array([v * np.cos(pose[2]), v * np.sin(pose[2]), w])
    return None


def _in_stand_frame(stand: np.ndarray, along: float, lateral: float, yaw: float) -> np.ndarray:
    c, s = np.cos(stand[2]), np.sin(stand[2])
    xy = stand[:2] + along * np.array([c, s]) + lateral * np.array([-s, c])
    return np.array([*xy, stand[2] + yaw])


def test_corridor_follower_fixes_a_sideways_offset_without_shuttling() -> None:
    """6 cm to the side, 0.22 m short of the stand pose: it backed up and drove in 0.1 m at a
    time, undoing its own steering, for 100 steps (Open Fridge seed 1000000024)."""
    from mopa_rl.envs.minihab.demonstrators.nav import NavConfig
    from mopa_rl.envs.minihab.furniture import FRIDGE

    stand = FRIDGE.stand(0.0)
    for lateral in (-0.065, 0.065, -0.1):
        arrived = _unicycle(_in_stand_frame(stand, -0.22, lateral, 0.0), stand, NavConfig(), 200)
        assert arrived is not None and arrived < 60, (lateral, arrived)


def test_furniture_base_backs_out_instead_of_turning_round() -> None:
    """Between the stand pose and the fixture, facing it (the Open/Close start box): the
    furniture demonstrators back straight out to the approach point; Pick/Place keep turning
    round."""
    from mopa_rl.envs.minihab.demonstrators.nav import NavConfig, drive_to
    from mopa_rl.envs.minihab.furniture import DRAWER

    stand = DRAWER.stand(0.0)
    base = _in_stand_frame(stand, 0.3, 0.02, 0.1)
    backs = drive_to(base, stand, NavConfig(reverse=True))
    assert backs.forward < 0 and abs(backs.heading_error) < 0.2, backs
    turns = drive_to(base, stand, NavConfig())
    assert turns.forward == 0 and abs(turns.yaw) > 0.5, turns
    forward = _unicycle(base, stand, NavConfig(), 300)
    backwards = _unicycle(base, stand, NavConfig(reverse=True), 300)
    assert backwards is not None and forward is not None and backwards < forward - 20


def test_fridge_grip_keeps_the_arm_near_rest() -> None:
    """The fridge grip (torso lowered, a steeper approach) leaves every arm joint within 1.5 rad
    of rest (the wrist flex was 2.0 rad away: 50 steps back to rest), with 4 cm of reach to
    spare either way along the approach."""
    from mopa_rl.envs.minihab.demonstrators.arm import ARM_REST, Frame
    from mopa_rl.envs.minihab.demonstrators.furniture import FurniturePolicy
    from mopa_rl.envs.minihab.furniture import FRIDGE

    ik = FurniturePolicy().arm.ik
    g = FRIDGE.grip
    stand = FRIDGE.stand(0.0)
    frame = Frame(np.array([stand[0], stand[1], 0.0]), float(stand[2]))
    inward = -FRIDGE.pull_direction(0.0)
    axis = np.array([np.cos(g.pitch) * inward[0], np.cos(g.pitch) * inward[1], -np.sin(g.pitch)])
    for shift in (-0.04, 0.0, 0.04):
        target = frame.to_local(FRIDGE.handle_closed + shift * axis)
        sol = ik.solve(target, g.torso, g.roll, g.pitch)
        assert sol is not None, shift
        if shift == 0.0:
            away = np.abs((sol.q - ARM_REST + np.pi) % (2 * np.pi) - np.pi)
            assert away.max() < 1.5, away
