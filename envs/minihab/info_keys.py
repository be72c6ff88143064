"""The ``("info", <name>)`` entries of MiniHAB skills: what each kind of skill reports, and the
one key set that lets different skills share a collector or a ``ParallelEnv``.

TorchRL's batched envs and multi-process collectors stack the workers' tensordicts, which needs the
same keys everywhere. Pick, Place and Open/Close report different checks (:mod:`.checks` and
:meth:`.env.MiniHABEnv.evaluate`), so an env built for a mixed suite is given
:func:`info_keys_for` ``(skills)`` as ``make_env(..., info_keys=...)``: every entry of that set
appears in its spec and outputs, and the checks its task does not report are filled with a fixed
"not applicable" value (:data:`mopa_rl.envs.maniskill_env.INFO_FILLERS`: ``False`` for bool flags,
``NaN`` for float entries). ``env.task_info_keys`` says which entries the task itself reports.

================================  ========  ====  =====  ====  =====  ================
key                               dtype     pick  place  open  close  filler elsewhere
================================  ========  ====  =====  ====  =====  ================
``is_grasped``                    bool      x     x      x     x
``ee_rest``                       bool      x     x      x     x
``is_static``                     bool      x     x      x     x
``cumulative_force_within_limit`` bool      x     x      x     x
``robot_rest``                    bool      x     x      x     x
``obj_dropped``                   bool      x     x                   False
``obj_at_goal``                   bool            x                   False
``articulation_open``             bool                   x            False
``articulation_closed``           bool                         x      False
``articulation_qpos``             float32                x     x      NaN
``articulation_fraction``         float32                x     x      NaN
``robot_force``                   float32   x     x      x     x
``robot_cumulative_force``        float32   x     x      x     x
================================  ========  ====  =====  ====  =====  ================

A test builds every skill and checks that it reports exactly its verb's keys with these dtypes.
"""

from __future__ import annotations

from collections.abc import Iterable

import torch

from .suites import SKILLS

__all__ = ["MINIHAB_INFO_KEYS", "VERB_INFO_KEYS", "info_keys_for"]

_COMMON = ("is_grasped", "ee_rest", "is_static", "cumulative_force_within_limit", "robot_rest")
_FORCES = ("robot_force", "robot_cumulative_force")
_JOINT = ("articulation_qpos", "articulation_fraction")

#: The info keys each kind of skill reports (``SkillSpec.verb`` -> keys).
VERB_INFO_KEYS: dict[str, tuple[str, ...]] = {
    "pick": (*_COMMON, "obj_dropped", *_FORCES),
    "place": (*_COMMON, "obj_at_goal", "obj_dropped", *_FORCES),
    "open": (*_COMMON, "articulation_open", *_JOINT, *_FORCES),
    "close": (*_COMMON, "articulation_closed", *_JOINT, *_FORCES),
}

#: Every info key a MiniHAB skill reports, with its dtype (the union over all skills).
MINIHAB_INFO_KEYS: dict[str, torch.dtype] = {
    **{k: torch.bool for k in _COMMON},
    "obj_dropped": torch.bool,
    "obj_at_goal": torch.bool,
    "articulation_open": torch.bool,
    "articulation_closed": torch.bool,
    **{k: torch.float32 for k in (*_JOINT, *_FORCES)},
}


def info_keys_for(skills: Iterable[str]) -> dict[str, torch.dtype]:
    """The union of the info keys of ``skills`` (MiniHAB env ids) with their dtypes, in
    :data:`MINIHAB_INFO_KEYS`'s order: pass it as ``make_env(..., info_keys=...)`` to every env
    that must stack with the others."""
    reported: set[str] = set()
    for skill in skills:
        if skill not in SKILLS:
            raise KeyError(
                f"info_keys_for: {skill!r} is not a MiniHAB skill; known: {list(SKILLS)}"
            )
        reported.update(VERB_INFO_KEYS[SKILLS[skill].verb])
    return {k: dtype for k, dtype in MINIHAB_INFO_KEYS.items() if k in reported}
