"""Embodiments: how a robot's native action vector relates to MoPA's whole-body action.

MoPA predicts a whole-body action split into a manipulation branch and a mobility branch. A robot's
controller usually takes a longer vector (Fetch's ``pd_joint_delta_pos`` has 13 entries, the head
included). An :class:`Embodiment` records, as data, which whole-body entry drives each controller
entry (or which constant holds it still), which entries form each branch, which joints are virtual
(dropped from the proprioceptive state) and which cameras the policy sees. Another robot, e.g. a
17-D two-arm base, is a new instance or a YAML file, not new code.

A ManiSkill trajectory file names its robot (``env_info.env_kwargs.robot_uids``) and controller
(each episode's ``control_mode``); :data:`CONTROLLER_EMBODIMENTS` maps that pair to an embodiment
(Fetch, and ManiSkill's Panda with four controllers, as fixed-base arms with no mobility branch).
:data:`MOPA_DUAL_ARM` is the paper's real robot (two arms, a lift, an omnidirectional base, three
cameras; docs/robots.md), recorded as LeRobot data rather than driven through ManiSkill.

This module imports no simulator: the data pipeline uses it to reduce recorded 13-D actions to the
11-D whole-body action.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch

__all__ = [
    "CONTROLLER_EMBODIMENTS",
    "FETCH",
    "MOPA_DUAL_ARM",
    "PANDA_EMBODIMENTS",
    "Embodiment",
    "embodiment_for_controller",
    "get_embodiment",
    "register_embodiment",
]


@dataclass(frozen=True)
class Embodiment:
    """Action and observation layout of one robot.

    Attributes:
        name: registry name (``"fetch"``).
        action_names: names of the whole-body action entries, length ``action_dim``.
        manip_indices: whole-body indices of the manipulation branch (``d_man`` of them).
        mobile_indices: whole-body indices of the mobility branch (``d_mob`` of them).
        robot_action_names: names of the controller's native action entries, in controller order;
            checked against the simulator's controllers when an env is built.
        robot_action_source: for each native entry, the whole-body index that drives it, or ``None``
            when it is held at ``robot_action_fill`` (e.g. Fetch's head).
        robot_action_fill: the value used for entries whose source is ``None``.
        virtual_joints: joints the simulator exposes but a real robot does not report (Fetch's
            planar base joints); removed from ``qpos``/``qvel`` in the state.
        cameras: camera names the policy sees, in order.
        control_mode: the simulator controller this layout belongs to.
        state_names: names of the proprioceptive state entries, when the embodiment fixes them
            (a real robot's recording); empty when the data decides (Fetch: MS-HAB's 42-D layout,
            ``mopa_rl.data.schema``). Left out of :meth:`to_dict` when empty, so the cache keys
            and checkpoints of embodiments without it are unchanged.
    """

    name: str
    action_names: tuple[str, ...]
    manip_indices: tuple[int, ...]
    mobile_indices: tuple[int, ...]
    robot_action_names: tuple[str, ...]
    robot_action_source: tuple[int | None, ...]
    robot_action_fill: tuple[float, ...] = ()
    virtual_joints: tuple[str, ...] = ()
    cameras: tuple[str, ...] = ()
    control_mode: str = "pd_joint_delta_pos"
    state_names: tuple[str, ...] = ()
    _fill_values: torch.Tensor = field(init=False, repr=False, compare=False)
    _native_index: torch.Tensor = field(init=False, repr=False, compare=False)
    # (device, dtype) -> (native vector with the fill values, native index of each whole-body
    # entry): to_robot_action runs on every env step, so its constants are built once.
    _to_robot_cache: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = len(self.action_names)
        branches = list(self.manip_indices) + list(self.mobile_indices)
        if sorted(branches) != list(range(d)):
            raise ValueError(
                f"embodiment {self.name!r}: manip_indices {list(self.manip_indices)} and "
                f"mobile_indices {list(self.mobile_indices)} must together cover 0..{d - 1} "
                "exactly once"
            )
        n = len(self.robot_action_names)
        if len(self.robot_action_source) != n:
            raise ValueError(
                f"embodiment {self.name!r}: robot_action_source has {len(self.robot_action_source)} "
                f"entries, robot_action_names has {n}"
            )
        fill = tuple(self.robot_action_fill) or (0.0,) * n
        if len(fill) != n:
            raise ValueError(
                f"embodiment {self.name!r}: robot_action_fill has {len(fill)} entries, expected {n}"
            )
        used = [s for s in self.robot_action_source if s is not None]
        bad = [s for s in used if not 0 <= s < d]
        if bad:
            raise ValueError(
                f"embodiment {self.name!r}: robot_action_source refers to whole-body indices {bad} "
                f"outside 0..{d - 1}"
            )
        if sorted(used) != list(range(d)):
            raise ValueError(
                f"embodiment {self.name!r}: every whole-body entry must drive exactly one robot "
                f"entry; robot_action_source uses {sorted(used)}"
            )
        object.__setattr__(self, "robot_action_fill", fill)
        object.__setattr__(self, "_fill_values", torch.tensor(fill, dtype=torch.float32))
        native = [0] * d
        for i, s in enumerate(self.robot_action_source):
            if s is not None:
                native[s] = i
        object.__setattr__(self, "_native_index", torch.tensor(native, dtype=torch.long))
        object.__setattr__(self, "_to_robot_cache", {})

    # -- sizes --------------------------------------------------------------------------------
    @property
    def action_dim(self) -> int:
        """Whole-body action size (11 for Fetch)."""
        return len(self.action_names)

    @property
    def robot_action_dim(self) -> int:
        """Native controller action size (13 for Fetch)."""
        return len(self.robot_action_names)

    @property
    def state_dim(self) -> int | None:
        """Size of the state the embodiment declares (``len(state_names)``); ``None``: the data's."""
        return len(self.state_names) or None

    @property
    def d_man(self) -> int:
        return len(self.manip_indices)

    @property
    def d_mob(self) -> int:
        return len(self.mobile_indices)

    @property
    def held_indices(self) -> tuple[int, ...]:
        """Native entries that no whole-body entry drives (held at their fill value)."""
        return tuple(i for i, s in enumerate(self.robot_action_source) if s is None)

    # -- conversions --------------------------------------------------------------------------
    def to_robot_action(self, action: torch.Tensor) -> torch.Tensor:
        """Whole-body ``(..., action_dim)`` -> native ``(..., robot_action_dim)``.

        Held entries get their fill value (Fetch: the head stays still).
        """
        if action.shape[-1] != self.action_dim:
            raise ValueError(
                f"embodiment {self.name!r}: expected whole-body actions of size {self.action_dim}, "
                f"got shape {tuple(action.shape)}"
            )
        key = (action.device, action.dtype)
        cached = self._to_robot_cache.get(key)
        if cached is None:
            fill = self._fill_values.to(device=action.device, dtype=action.dtype)
            cached = (fill, self._native_index.to(action.device))
            self._to_robot_cache[key] = cached
        fill, native = cached
        # The fill vector, broadcast over the batch, with the driven entries written in place.
        out = fill.expand(*action.shape[:-1], -1).clone()
        return out.index_copy_(-1, native, action)

    def from_robot_action(self, robot_action: torch.Tensor) -> torch.Tensor:
        """Native ``(..., robot_action_dim)`` -> whole-body ``(..., action_dim)`` (held entries dropped)."""
        if robot_action.shape[-1] != self.robot_action_dim:
            raise ValueError(
                f"embodiment {self.name!r}: expected native actions of size "
                f"{self.robot_action_dim}, got shape {tuple(robot_action.shape)}"
            )
        return robot_action.index_select(-1, self._native_index.to(robot_action.device))

    def held_deviation(self, robot_action: torch.Tensor) -> torch.Tensor:
        """Largest ``|value - fill|`` over held entries, per row ``(...)``; 0 when none are held."""
        if not self.held_indices:
            return robot_action.new_zeros(robot_action.shape[:-1])
        idx = list(self.held_indices)
        fill = self._fill_values[idx].to(robot_action.device, robot_action.dtype)
        return (robot_action[..., idx] - fill).abs().amax(dim=-1)

    def split(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Whole-body ``(..., action_dim)`` -> ``((..., d_man), (..., d_mob))``."""
        return action[..., list(self.manip_indices)], action[..., list(self.mobile_indices)]

    def merge(self, manip: torch.Tensor, mobile: torch.Tensor) -> torch.Tensor:
        """Inverse of :meth:`split`: ``((..., d_man), (..., d_mob))`` -> ``(..., action_dim)``."""
        out = manip.new_empty((*manip.shape[:-1], self.action_dim))
        out[..., list(self.manip_indices)] = manip
        out[..., list(self.mobile_indices)] = mobile
        return out

    # -- (de)serialisation --------------------------------------------------------------------
    def to_dict(self) -> dict[str, Any]:
        out = {
            f.name: list(v) if isinstance(v := getattr(self, f.name), tuple) else v
            for f in dataclasses.fields(self)
            if f.init
        }
        if not self.state_names:  # keeps the dicts (cache keys, checkpoints) of older embodiments
            del out["state_names"]
        return out

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Embodiment:
        """Build from a mapping (a YAML file, a checkpoint's metadata); unknown keys are refused."""
        names = {f.name for f in dataclasses.fields(cls) if f.init}
        unknown = sorted(set(data) - names)
        if unknown:
            raise ValueError(
                f"unknown embodiment field(s) {unknown}; expected some of {sorted(names)}"
            )
        kwargs = {
            k: tuple(v) if isinstance(v, Sequence) and not isinstance(v, str) else v
            for k, v in data.items()
        }
        return cls(**kwargs)


_ARM = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "upperarm_roll_joint",
    "elbow_flex_joint",
    "forearm_roll_joint",
    "wrist_flex_joint",
    "wrist_roll_joint",
)

#: Fetch in ManiSkill / ManiSkill-HAB with ``pd_joint_delta_pos``: native 13-D action
#: [arm 7, gripper 1, head pan, head tilt, torso, base forward velocity, base yaw rate];
#: whole-body 11-D action [arm 7, gripper 1 | torso 1, base 2] with the head held still (MS-HAB).
FETCH = Embodiment(
    name="fetch",
    action_names=(*_ARM, "gripper", "torso_lift_joint", "base_forward", "base_yaw"),
    manip_indices=tuple(range(8)),
    mobile_indices=(8, 9, 10),
    robot_action_names=(
        *_ARM,
        "gripper[0]",
        "head_pan_joint",
        "head_tilt_joint",
        "torso_lift_joint",
        "base[0]",
        "base[1]",
    ),
    robot_action_source=(0, 1, 2, 3, 4, 5, 6, 7, None, None, 8, 9, 10),
    virtual_joints=("root_x_axis_joint", "root_y_axis_joint", "root_z_rotation_joint"),
    cameras=("fetch_head", "fetch_hand"),
)


def _fixed_arm(name: str, control_mode: str, entries: Sequence[str]) -> Embodiment:
    """A fixed-base arm: the whole-body action is the native one, all in the manipulation branch
    (no mobility branch, ``d_mob = 0``)."""
    return Embodiment(
        name=name,
        action_names=tuple(entries),
        manip_indices=tuple(range(len(entries))),
        mobile_indices=(),
        robot_action_names=tuple(entries),
        robot_action_source=tuple(range(len(entries))),
        control_mode=control_mode,
    )


_PANDA_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
#: ManiSkill's Panda (``panda``, ``panda_wristcam``) per controller; entry names as
#: ``envs.maniskill_env`` reads them from the controller (``arm[i]`` for end-effector deltas).
PANDA_EMBODIMENTS: tuple[Embodiment, ...] = (
    _fixed_arm("panda_joint_delta_pos", "pd_joint_delta_pos", (*_PANDA_JOINTS, "gripper[0]")),
    _fixed_arm("panda_joint_pos", "pd_joint_pos", (*_PANDA_JOINTS, "gripper[0]")),
    _fixed_arm(
        "panda_ee_delta_pos", "pd_ee_delta_pos", (*(f"arm[{i}]" for i in range(3)), "gripper[0]")
    ),
    _fixed_arm(
        "panda_ee_delta_pose",
        "pd_ee_delta_pose",
        (*(f"arm[{i}]" for i in range(6)), "gripper[0]"),
    ),
)


def _side(side: str) -> tuple[str, ...]:
    return (*(f"{side}_joint{i}" for i in range(1, 7)), f"{side}_gripper")


_DUAL_ARM_ACTIONS = (*_side("left"), *_side("right"), "base_vx", "base_vy", "base_wz")

#: The paper's real robot ("Real-World Experiments"): an omnidirectional base, a vertical lift, two
#: 6-DoF arms with grippers and three cameras (head, left wrist, right wrist). The paper gives a
#: 17-D whole-body action "including base velocities [v_x, v_y, omega_z]" but not its breakdown;
#: two arms of 6 joints and a gripper (14) plus the base's 3 velocities is the only split of 17 that
#: contains both arms, both grippers and the base, so the lift is *not* commanded per step (assumed:
#: it is set per task and held; its height is in the state). Layout:
#:
#: - manipulation branch (14): ``left_joint1..6, left_gripper, right_joint1..6, right_gripper``
#:   (joint position targets in rad, gripper opening);
#: - mobility branch (3): ``base_vx, base_vy`` (m/s) and ``base_wz`` (rad/s) in the base frame.
#:
#: The robot's native action is the whole-body action (no held entries). The 18-D state is the
#: measured arm joints and grippers (14, same order), the lift height (m) and the base's measured
#: velocities (3). A deployment that also drives the lift is another embodiment (18-D actions).
MOPA_DUAL_ARM = Embodiment(
    name="mopa_dual_arm",
    action_names=_DUAL_ARM_ACTIONS,
    manip_indices=tuple(range(14)),
    mobile_indices=(14, 15, 16),
    robot_action_names=_DUAL_ARM_ACTIONS,
    robot_action_source=tuple(range(17)),
    cameras=("head", "left_wrist", "right_wrist"),
    control_mode="joint_pos_base_vel",
    state_names=(
        *(f"{n}_pos" for n in _DUAL_ARM_ACTIONS[:14]),
        "lift_height",
        "base_vx",
        "base_vy",
        "base_wz",
    ),
)

_REGISTRY: dict[str, Embodiment] = {
    "fetch": FETCH,
    MOPA_DUAL_ARM.name: MOPA_DUAL_ARM,
    **{e.name: e for e in PANDA_EMBODIMENTS},
}

#: ``(robot uid, control mode) -> embodiment name``: how a ManiSkill trajectory file's
#: ``env_info.env_kwargs.robot_uids`` and its episodes' ``control_mode`` pick the action layout
#: (docs/formats.md section 4). Extend it with ``register_embodiment(emb, robots=(...))``.
CONTROLLER_EMBODIMENTS: dict[tuple[str, str], str] = {
    ("fetch", "pd_joint_delta_pos"): "fetch",
    **{
        (robot, e.control_mode): e.name
        for e in PANDA_EMBODIMENTS
        for robot in ("panda", "panda_wristcam")
    },
}


def register_embodiment(embodiment: Embodiment, robots: Sequence[str] = ()) -> None:
    """Make ``embodiment`` available to :func:`get_embodiment` under its name, and to
    :func:`embodiment_for_controller` for each ManiSkill robot uid in ``robots`` with its
    ``control_mode``."""
    _REGISTRY[embodiment.name] = embodiment
    for robot in robots:
        CONTROLLER_EMBODIMENTS[(robot, embodiment.control_mode)] = embodiment.name


def embodiment_for_controller(robot: str, control_mode: str) -> Embodiment:
    """The registered embodiment of ManiSkill robot ``robot`` driven by ``control_mode``.

    Raises:
        KeyError: no embodiment is registered for the pair; the message lists the known pairs.
    """
    name = CONTROLLER_EMBODIMENTS.get((robot, control_mode))
    if name is None:
        known = ", ".join(f"{r}/{c}" for r, c in sorted(CONTROLLER_EMBODIMENTS))
        raise KeyError(
            f"no embodiment for robot {robot!r} with control mode {control_mode!r} (known: {known}); "
            "register one with mopa_rl.embodiment.register_embodiment(emb, robots=[...])"
        )
    return _REGISTRY[name]


def get_embodiment(spec: str | Embodiment | Mapping[str, Any]) -> Embodiment:
    """An embodiment from its registry name, a mapping of its fields, or itself."""
    if isinstance(spec, Embodiment):
        return spec
    if isinstance(spec, Mapping):
        return Embodiment.from_dict(spec)
    try:
        return _REGISTRY[spec]
    except KeyError:
        raise KeyError(
            f"unknown embodiment {spec!r}; registered: {sorted(_REGISTRY)} "
            "(or pass a mapping of Embodiment fields)"
        ) from None
