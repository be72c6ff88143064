"""Where episodes fail: each success check of a skill, tracked over an episode and rated per skill.

MS-HAB's success is a conjunction (Pick: grasped, end effector at rest, arm at rest, robot static,
contact force within the limit), so a success rate alone does not say which part a policy misses.
:class:`CheckTracker` follows every boolean check the task reports under ``("info", ...)`` (plus
``success`` and ``fail``) through one episode: whether it was ever true, whether it is true at the
end, and the first step it became true; every float entry (e.g. the articulation's joint fraction)
by its final and largest value. :func:`skill_breakdown` turns those into per-skill rates
("grasped 60%, at rest 10%, static at the end 5%").
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import torch
from tensordict import TensorDictBase

__all__ = ["CheckTracker", "skill_breakdown"]

_TOP_LEVEL = ("success", "fail")


@dataclass
class CheckTracker:
    """Per-episode record of every check (call :meth:`update` after each step)."""

    ever: dict[str, bool] = field(default_factory=dict)
    end: dict[str, bool] = field(default_factory=dict)
    first: dict[str, int | None] = field(default_factory=dict)
    value_end: dict[str, float] = field(default_factory=dict)
    value_max: dict[str, float] = field(default_factory=dict)

    def update(self, step: int, nxt: TensorDictBase, keys: Sequence[str] | None = None) -> None:
        """Read the checks of one step (``nxt``: the step's ``"next"`` tensordict, batch of one;
        ``step``: 1 for the first action). ``keys``: the info entries to follow (default all;
        a suite-wide key set passes the task's own so that fillers are not rated)."""
        info = nxt.get("info", None)
        names = list(info.keys()) if info is not None else []
        if keys is not None:
            wanted = set(keys)
            names = [k for k in names if k in wanted]
        flags = {k: nxt.get(k) for k in _TOP_LEVEL if nxt.get(k, None) is not None}
        for name in names:
            v = info.get(name)
            if v.dtype == torch.bool:
                flags[name] = v
            else:
                x = float(v.reshape(-1)[0])
                self.value_end[name] = x
                self.value_max[name] = max(self.value_max.get(name, x), x)
        for name, v in flags.items():
            on = bool(v.reshape(-1)[0])
            self.end[name] = on
            if on and not self.ever.get(name, False):
                self.first[name] = step
            self.ever[name] = self.ever.get(name, False) or on
            self.first.setdefault(name, None)

    def to_dict(self) -> tuple[dict[str, dict[str, Any]], dict[str, dict[str, float]]]:
        """``(checks, values)``: ``{check: {"ever", "end", "first"}}``, ``{entry: {"end", "max"}}``
        (the order puts the task's checks first, then ``success`` and ``fail``)."""
        order = [k for k in self.ever if k not in _TOP_LEVEL] + [
            k for k in _TOP_LEVEL if k in self.ever
        ]
        checks = {
            k: {"ever": self.ever[k], "end": self.end[k], "first": self.first[k]} for k in order
        }
        values = {k: {"end": self.value_end[k], "max": self.value_max[k]} for k in self.value_end}
        return checks, values


def _mean(xs: Sequence[float]) -> float | None:
    return sum(xs) / len(xs) if xs else None


def skill_breakdown(
    episodes: Iterable[tuple[Mapping[str, Mapping[str, Any]], Mapping[str, Mapping[str, float]]]],
) -> dict[str, dict[str, Any]]:
    """Rates over one skill's episodes, each given as its ``(checks, values)``.

    Returns ``{check: {"ever": %, "end": %, "first_step": mean first step where it became true
    (None if never)}}`` and, under ``"values"``, ``{entry: {"end": mean, "max": mean}}``.
    """
    seen: dict[str, list[Mapping[str, Any]]] = {}
    vals: dict[str, list[Mapping[str, float]]] = {}
    n = 0
    for checks, values in episodes:
        n += 1
        for k, c in checks.items():
            seen.setdefault(k, []).append(c)
        for k, v in values.items():
            vals.setdefault(k, []).append(v)
    out: dict[str, dict[str, Any]] = {}
    for k, cs in seen.items():
        firsts = [c["first"] for c in cs if c["first"] is not None]
        out[k] = {
            "ever": 100.0 * sum(bool(c["ever"]) for c in cs) / n,
            "end": 100.0 * sum(bool(c["end"]) for c in cs) / n,
            "first_step": _mean(firsts),
        }
    if vals:
        out["values"] = {
            k: {"end": _mean([v["end"] for v in vs]), "max": _mean([v["max"] for v in vs])}
            for k, vs in vals.items()
        }
    return out
