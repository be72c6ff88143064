"""The (robot, control mode) -> embodiment table that reads ManiSkill files' actions."""

from __future__ import annotations

import pytest
import torch

from mopa_rl.embodiment import (
    CONTROLLER_EMBODIMENTS,
    FETCH,
    Embodiment,
    embodiment_for_controller,
    get_embodiment,
    register_embodiment,
)


def test_known_controllers_resolve_to_their_layouts() -> None:
    assert embodiment_for_controller("fetch", "pd_joint_delta_pos") is FETCH
    panda = embodiment_for_controller("panda_wristcam", "pd_ee_delta_pose")
    assert (panda.name, panda.robot_action_dim, panda.d_man, panda.d_mob) == (
        "panda_ee_delta_pose",
        7,
        7,
        0,
    )
    a = torch.randn(3, 7)
    assert torch.equal(panda.from_robot_action(a), a) and torch.equal(panda.to_robot_action(a), a)


def test_unknown_controller_lists_the_known_ones_and_registration_adds_one() -> None:
    with pytest.raises(KeyError, match=r"'xarm6_robotiq'.*fetch/pd_joint_delta_pos"):
        embodiment_for_controller("xarm6_robotiq", "pd_joint_delta_pos")
    names = (*(f"j{i}" for i in range(6)), "gripper[0]")
    xarm = Embodiment(
        name="test_xarm6",
        action_names=names,
        manip_indices=tuple(range(7)),
        mobile_indices=(),
        robot_action_names=names,
        robot_action_source=tuple(range(7)),
    )
    try:
        register_embodiment(xarm, robots=["xarm6_robotiq"])
        assert embodiment_for_controller("xarm6_robotiq", "pd_joint_delta_pos") is xarm
        assert get_embodiment("test_xarm6") is xarm
    finally:
        CONTROLLER_EMBODIMENTS.pop(("xarm6_robotiq", "pd_joint_delta_pos"), None)
