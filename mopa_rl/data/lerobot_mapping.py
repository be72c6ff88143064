"""How LeRobot features map onto a buffer's rows for an :class:`~mopa_rl.embodiment.Embodiment`.

Export names features the LeRobot way: ``observation.images.<camera>`` (camera names from the
embodiment), ``observation.state``, ``action`` (the whole-body action, named by the embodiment),
the instruction as the ``task``, and the per-step flags as ``next.done``, ``next.success``,
``next.terminated``, ``next.truncated``, ``next.fail``.

Import reads the dataset's ``info.json`` features, never assuming Fetch: each of the embodiment's
cameras is found under ``observation.images.<camera>`` (or where :attr:`LeRobotMapping.cameras`
says), the state width comes from the dataset (and must be the embodiment's ``state_dim`` when it
declares one), and the action is either the whole-body action
(``embodiment.action_dim`` entries) or the robot's native one (``robot_action_dim``, reduced with
``embodiment.from_robot_action``). A mismatch raises :class:`LeRobotMappingError` naming the feature.
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Literal

from mopa_rl.data.lerobot_format import IMAGE_PREFIX
from mopa_rl.embodiment import Embodiment

__all__ = ["FLAG_FEATURES", "LeRobotLayout", "LeRobotMapping", "LeRobotMappingError"]

#: Buffer flag name -> LeRobot feature.
FLAG_FEATURES: dict[str, str] = {
    "done": "next.done",
    "success": "next.success",
    "terminated": "next.terminated",
    "truncated": "next.truncated",
    "fail": "next.fail",
}


class LeRobotMappingError(ValueError):
    """A dataset's features do not fit the embodiment; names the dataset and the feature."""


@dataclass(frozen=True)
class LeRobotMapping:
    """Which dataset features feed which buffer keys (all optional; defaults are lerobot's names).

    Attributes:
        cameras: our camera name -> dataset feature (``"observation.images.top"`` or just
            ``"top"``); cameras not listed are looked up under their own name.
        state_key: the state feature.
        action_key: the action feature.
        action_space: ``"whole_body"`` (``embodiment.action_dim`` entries), ``"native"``
            (``robot_action_dim``, reduced with ``from_robot_action``) or ``"auto"`` (by width).
        state_dim: the state width the caller needs (``None``: take the dataset's).
    """

    cameras: Mapping[str, str] = field(default_factory=dict)
    state_key: str = "observation.state"
    action_key: str = "action"
    action_space: Literal["auto", "whole_body", "native"] = "auto"
    state_dim: int | None = None

    def __post_init__(self) -> None:
        if self.action_space not in ("auto", "whole_body", "native"):
            raise ValueError(
                f"action_space={self.action_space!r}: expected auto, whole_body or native"
            )

    @classmethod
    def from_any(cls, spec: LeRobotMapping | Mapping[str, Any] | None) -> LeRobotMapping:
        if spec is None:
            return cls()
        if isinstance(spec, LeRobotMapping):
            return spec
        names = set(cls.__dataclass_fields__)
        unknown = sorted(set(spec) - names)
        if unknown:
            raise ValueError(
                f"unknown LeRobot mapping field(s) {unknown}; expected some of {sorted(names)}"
            )
        return cls(**{k: (dict(v) if k == "cameras" else v) for k, v in spec.items()})

    def camera_feature(self, camera: str) -> str:
        name = self.cameras.get(camera, camera)
        return name if name.startswith(IMAGE_PREFIX) else IMAGE_PREFIX + name


@dataclass(frozen=True)
class LeRobotLayout:
    """A dataset resolved against an embodiment: what to read and how to store it.

    Attributes:
        cameras: our camera -> dataset feature; image_hw: ``(H, W)`` (``None`` without cameras).
        channels_first: the dataset stores images ``(3, H, W)`` (by its ``names``).
        state_key, state_dim; action_key; native_action: the action is the robot's native one.
        flags: buffer flag name -> dataset feature, for the flags the dataset has.
    """

    cameras: dict[str, str]
    image_hw: tuple[int, int] | None
    channels_first: bool
    state_key: str
    state_dim: int
    action_key: str
    native_action: bool
    flags: dict[str, str]

    def keys(self) -> list[str]:
        """The dataset features to read."""
        return [*self.cameras.values(), self.state_key, self.action_key, *self.flags.values()]


def _feature(
    features: Mapping[str, Any], key: str, where: str, what: str, have: Sequence[str]
) -> Mapping[str, Any]:
    if key not in features:
        raise LeRobotMappingError(
            f"{where}: no feature {key!r} ({what}); the dataset has {sorted(have)}"
        )
    return features[key]


def _image_hw(key: str, feature: Mapping[str, Any], where: str) -> tuple[tuple[int, int], bool]:
    shape, names = list(feature.get("shape", [])), feature.get("names") or []
    if (
        feature.get("dtype") not in ("image", "video")
        or len(shape) != 3
        or 3
        not in (
            shape[0],
            shape[2],
        )
    ):
        raise LeRobotMappingError(
            f"{where}: feature {key!r} is {feature.get('dtype')} {shape}; expected an RGB image "
            "or video of shape [H, W, 3]"
        )
    first = (list(names[:1]) == ["channels"]) or (shape[2] != 3 and shape[0] == 3)
    return ((shape[1], shape[2]) if first else (shape[0], shape[1])), first


def _vector_dim(key: str, feature: Mapping[str, Any], where: str) -> int:
    shape = list(feature.get("shape", []))
    if feature.get("dtype") not in ("float32", "float64") or len(shape) != 1:
        raise LeRobotMappingError(
            f"{where}: feature {key!r} is {feature.get('dtype')} {shape}; expected a float vector"
        )
    return int(shape[0])


def _native(mapping: LeRobotMapping, emb: Embodiment, dim: int, key: str, where: str) -> bool:
    fits = {"whole_body": dim == emb.action_dim, "native": dim == emb.robot_action_dim}
    if mapping.action_space != "auto":
        if not fits[mapping.action_space]:
            want = emb.action_dim if mapping.action_space == "whole_body" else emb.robot_action_dim
            raise LeRobotMappingError(
                f"{where}: feature {key!r} has {dim} entries; embodiment {emb.name!r}'s "
                f"{mapping.action_space} action has {want}"
            )
        return mapping.action_space == "native"
    if fits["whole_body"]:
        return False
    if fits["native"]:
        return True
    raise LeRobotMappingError(
        f"{where}: feature {key!r} has {dim} entries; embodiment {emb.name!r} expects "
        f"{emb.action_dim} (whole-body) or {emb.robot_action_dim} (native controller)"
    )


def resolve_layout(
    features: Mapping[str, Any],
    embodiment: Embodiment,
    cameras: Sequence[str],
    mapping: LeRobotMapping,
    where: str,
) -> LeRobotLayout:
    """Match a dataset's ``features`` to ``embodiment``; raises naming the offending feature."""
    have = list(features)
    cams: dict[str, str] = {}
    sizes: dict[str, tuple[int, int]] = {}
    first = False
    for cam in cameras:
        key = mapping.camera_feature(cam)
        ft = _feature(
            features, key, where, f"camera {cam!r} of embodiment {embodiment.name!r}", have
        )
        sizes[key], first = _image_hw(key, ft, where)
        cams[cam] = key
    if len(set(sizes.values())) > 1:
        raise LeRobotMappingError(f"{where}: cameras differ in size {sizes}; the buffer needs one")
    state = _feature(features, mapping.state_key, where, "the proprioceptive state", have)
    state_dim = _vector_dim(mapping.state_key, state, where)
    if mapping.state_dim is not None and state_dim != mapping.state_dim:
        raise LeRobotMappingError(
            f"{where}: feature {mapping.state_key!r} has {state_dim} entries, expected "
            f"state_dim={mapping.state_dim}"
        )
    if mapping.state_dim is None and embodiment.state_dim not in (None, state_dim):
        # An embodiment that fixes its state (a real robot's layout) must get exactly that.
        raise LeRobotMappingError(
            f"{where}: feature {mapping.state_key!r} has {state_dim} entries; embodiment "
            f"{embodiment.name!r} expects {embodiment.state_dim} ({list(embodiment.state_names)})"
        )
    action = _feature(features, mapping.action_key, where, "the action", have)
    dim = _vector_dim(mapping.action_key, action, where)
    native = _native(mapping, embodiment, dim, mapping.action_key, where)
    names = action.get("names")
    expected = embodiment.robot_action_names if native else embodiment.action_names
    if isinstance(names, list) and names and tuple(names) != tuple(expected):
        warnings.warn(
            f"{where}: feature {mapping.action_key!r} names {names} differ from embodiment "
            f"{embodiment.name!r}'s {list(expected)}; entries are taken in order",
            stacklevel=3,
        )
    flags = {name: key for name, key in FLAG_FEATURES.items() if key in features}
    return LeRobotLayout(
        cameras=cams,
        image_hw=next(iter(sizes.values()), None),
        channels_first=first,
        state_key=mapping.state_key,
        state_dim=state_dim,
        action_key=mapping.action_key,
        native_action=native,
        flags=flags,
    )
