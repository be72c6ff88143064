"""Skill names and language instructions derived from demonstration file names.

MS-HAB names one file per skill target, ``<suite>/<verb>/<target>.h5`` (``set_table/pick/013_apple.h5``);
MiniHAB names files after the env id (``MiniHAB-PickApple-v0.h5``). When a file's json carries no
instruction, one is derived from the name by this rule:

1. ``<verb>/<target>`` with a known verb (the parent folder): the target loses a leading YCB number
   (``013_``), ``_``/``-`` become spaces, and the verb's template is filled:
   pick -> "pick up the {obj}", place -> "place the {obj}", open -> "open the {obj}",
   close -> "close the {obj}", navigate -> "navigate to the {obj}".
2. ``<Prefix>-<VerbObject>-v<N>`` (an env id): the middle part is split at capitals
   (``PickApple`` -> verb "pick", object "apple") and filled the same way.
3. Anything else: the name's words, lower-cased (``stack_cubes`` -> "stack cubes").

The suffixes of ManiSkill's ``replay_trajectory`` output (``<name>.<obs_mode>.<control_mode>.<backend>``)
are dropped first, and a built-in id has no prefix (``PickCube-v1.state.pd_joint_delta_pos.physx_cpu``
-> "pick up the cube").
"""

from __future__ import annotations

import re
from pathlib import Path

__all__ = ["VERB_TEMPLATES", "instruction_from_skill", "skill_name"]

VERB_TEMPLATES: dict[str, str] = {
    "pick": "pick up the {obj}",
    "place": "place the {obj}",
    "open": "open the {obj}",
    "close": "close the {obj}",
    "navigate": "navigate to the {obj}",
}
_ENV_ID = re.compile(r"^(?:[A-Za-z0-9]+-)?(?P<task>[A-Za-z0-9]+)-v\d+$")
_YCB_PREFIX = re.compile(r"^\d+_")


def skill_name(path: str | Path) -> str:
    """Skill name of a demo file: ``.../pick/013_apple.h5`` -> ``"pick/013_apple"``, else the stem."""
    path = Path(path)
    if path.parent.name.lower() in VERB_TEMPLATES:
        return f"{path.parent.name}/{path.stem}"
    return path.stem


def _words(text: str) -> str:
    return " ".join(re.split(r"[_\-\s]+", text.strip())).lower().strip()


def instruction_from_skill(skill: str) -> str:
    """Natural-language instruction for a skill name (rule in the module docstring)."""
    verb, _, target = skill.rpartition("/")
    target = target.split(".", 1)[0]
    if verb.lower() in VERB_TEMPLATES and target:
        obj = _words(_YCB_PREFIX.sub("", target))
        return VERB_TEMPLATES[verb.lower()].format(obj=obj)
    match = _ENV_ID.match(target)
    if match:
        parts = re.findall(r"[A-Z][a-z0-9]*|[a-z0-9]+", match["task"])
        if parts and parts[0].lower() in VERB_TEMPLATES and len(parts) > 1:
            obj = " ".join(p.lower() for p in parts[1:])
            return VERB_TEMPLATES[parts[0].lower()].format(obj=obj)
        return " ".join(p.lower() for p in parts)
    return _words(target)
