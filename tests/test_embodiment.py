"""Embodiment layouts: the 11 <-> 13 action mapping and its validation."""

from __future__ import annotations

import pytest
import torch

from mopa_rl.embodiment import FETCH, Embodiment, get_embodiment


def test_fetch_whole_body_to_native_puts_each_entry_in_place() -> None:
    a = torch.arange(1.0, 23.0).reshape(2, 11)
    r = FETCH.to_robot_action(a)
    assert r.shape == (2, 13)
    # arm 7 + gripper -> 0..7, head 8, 9 held at 0, torso -> 10, base forward/yaw -> 11, 12
    torch.testing.assert_close(r[:, :8], a[:, :8])
    assert torch.equal(r[:, 8:10], torch.zeros(2, 2))
    torch.testing.assert_close(r[:, 10:], a[:, 8:])
    torch.testing.assert_close(FETCH.from_robot_action(r), a)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_native_actions_of_any_batch_shape_and_dtype_match_the_layout(dtype: torch.dtype) -> None:
    emb = Embodiment.from_dict(
        {**FETCH.to_dict(), "name": "fetch_fill", "robot_action_fill": [0.5] * 13}
    )
    a = torch.randn(4, 3, 11, generator=torch.Generator().manual_seed(1)).to(dtype)
    r = emb.to_robot_action(a)
    assert r.shape == (4, 3, 13) and r.dtype == dtype
    for native, src in enumerate(emb.robot_action_source):  # the layout, entry by entry
        expected = torch.full((4, 3), 0.5, dtype=dtype) if src is None else a[..., src]
        assert torch.equal(r[..., native], expected), native
    r[..., 8] = 9.0  # a fresh tensor each call: writing into one output leaves the next alone
    assert emb.to_robot_action(a)[..., 8].eq(0.5).all()
    torch.testing.assert_close(emb.from_robot_action(r), a)


def test_fetch_branches() -> None:
    a = torch.randn(4, 3, 11, generator=torch.Generator().manual_seed(0))
    man, mob = FETCH.split(a)
    assert (FETCH.d_man, FETCH.d_mob, FETCH.action_dim, FETCH.robot_action_dim) == (8, 3, 11, 13)
    torch.testing.assert_close(man, a[..., :8])
    torch.testing.assert_close(mob, a[..., 8:])
    torch.testing.assert_close(FETCH.merge(man, mob), a)


def test_held_entries_use_their_fill_and_deviation_is_measured() -> None:
    fill = [0.0] * 8 + [0.25, -0.5] + [0.0] * 3
    emb = Embodiment.from_dict(
        {**FETCH.to_dict(), "name": "fetch_tilted", "robot_action_fill": fill}
    )
    r = emb.to_robot_action(torch.zeros(1, 11))
    assert r[0, 8].item() == 0.25 and r[0, 9].item() == -0.5
    assert emb.held_deviation(r).item() == 0.0
    r[0, 9] = 0.5
    assert emb.held_deviation(r).item() == pytest.approx(1.0)


def test_dict_round_trip_and_registry() -> None:
    assert Embodiment.from_dict(FETCH.to_dict()) == FETCH
    assert get_embodiment("fetch") is FETCH
    assert get_embodiment(FETCH.to_dict()) == FETCH
    with pytest.raises(KeyError, match="unknown embodiment 'panda'"):
        get_embodiment("panda")
    with pytest.raises(ValueError, match="unknown embodiment field"):
        Embodiment.from_dict({**FETCH.to_dict(), "arms": 2})


def test_a_two_arm_base_is_a_config_change() -> None:
    """A 17-D robot (2 arms x (6 + gripper) + lift + 3 base velocities) needs no code."""
    names = [f"l{i}" for i in range(7)] + [f"r{i}" for i in range(7)] + ["lift", "vx", "vy", "wz"]
    emb = Embodiment(
        name="twoarm",
        action_names=tuple([*names[:14], "lift", "vx", "vy"]),
        manip_indices=tuple(range(14)),
        mobile_indices=(14, 15, 16),
        robot_action_names=tuple(names),
        robot_action_source=(*range(14), 14, 15, 16, None),
    )
    r = emb.to_robot_action(torch.ones(1, 17))
    assert r.shape == (1, 18) and r[0, -1].item() == 0.0 and (emb.d_man, emb.d_mob) == (14, 3)


@pytest.mark.parametrize(
    "change, match",
    [
        ({"mobile_indices": [8, 9]}, "must together cover"),
        ({"robot_action_source": [0, 1, 2, 3, 4, 5, 6, 7, None, None, 8, 9, 9]}, "exactly one"),
        ({"robot_action_source": [0, 1, 2]}, "robot_action_source has 3 entries"),
        ({"robot_action_fill": [0.0]}, "robot_action_fill has 1 entries"),
        ({"robot_action_source": [0, 1, 2, 3, 4, 5, 6, 7, None, None, 8, 9, 11]}, "outside 0..10"),
    ],
)
def test_inconsistent_layouts_are_refused(change: dict, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        Embodiment.from_dict({**FETCH.to_dict(), **change})


def test_wrong_action_sizes_are_refused() -> None:
    with pytest.raises(ValueError, match="expected whole-body actions of size 11"):
        FETCH.to_robot_action(torch.zeros(2, 13))
    with pytest.raises(ValueError, match="expected native actions of size 13"):
        FETCH.from_robot_action(torch.zeros(2, 11))


def test_the_dual_arm_robot_splits_arms_from_base_velocities() -> None:
    from mopa_rl.embodiment import MOPA_DUAL_ARM as R

    assert get_embodiment("mopa_dual_arm") is R
    assert (R.action_dim, R.d_man, R.d_mob, R.robot_action_dim, R.state_dim) == (17, 14, 3, 17, 18)
    assert R.held_indices == () and R.cameras == ("head", "left_wrist", "right_wrist")
    a = torch.randn(2, 4, 17, generator=torch.Generator().manual_seed(0))
    man, mob = R.split(a)
    assert R.action_names[6] == "left_gripper" and R.action_names[13] == "right_gripper"
    assert list(R.action_names[14:]) == ["base_vx", "base_vy", "base_wz"]
    torch.testing.assert_close(mob, a[..., 14:])
    torch.testing.assert_close(R.merge(man, mob), a)
    assert torch.equal(R.to_robot_action(a), a)  # native = whole-body
    assert "lift_height" in R.state_names and "lift" not in " ".join(R.action_names)
    assert Embodiment.from_dict(R.to_dict()) == R


def test_state_names_stay_out_of_older_embodiments_dicts() -> None:
    # Cache keys and checkpoints hash/record to_dict(): Fetch's must not change with the new field.
    assert "state_names" not in FETCH.to_dict() and FETCH.state_dim is None
    assert Embodiment.from_dict(FETCH.to_dict()) == FETCH
