"""The takeover diagnostic: can the demonstrator still finish from the states the learner reaches?

DAgger labels the learner's states with the demonstrator's actions. That teaches only where the
demonstrator, started from such a state, actually recovers: a phase machine that cannot finish
from a half grasp or a base standing askew gives labels that lead nowhere. This module measures it.

The learner runs its held-out episodes as in an evaluation (:func:`~.runner.run_episodes`, same
seeds, same chunk execution). Every ``every`` steps, while its episode runs, the simulator state is
saved and a state-mode twin env (:class:`mopa_rl.envs.minihab.twin.DemonstratorTwin`) lets the
demonstrator play from it until the episode would end (success or the same time limit). The
learner's episode is only read, so its own outcome is the one an evaluation reports.

Reported per skill (:func:`summarize_takeovers`): the learner's success, the takeover success over
all probed states and over those of episodes the learner failed (the states DAgger's labels
matter for), per demonstrator phase at the probed state (``"drive"``, ``"descend"``, ``"lift"``,
...) and per stretch of the episode, each with a Wilson 95% interval. A restored state equals the
visited one up to float rounding (:mod:`mopa_rl.envs.sim_state`); a takeover's outcome is a
statistic of the demonstrator, not a replay.
"""

from __future__ import annotations

import json
import multiprocessing as mp
import os
from collections.abc import Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from .intervals import wilson_interval
from .runner import EpisodeSpec, PolicySpec, _chunks, _load_actor, run_episodes

__all__ = [
    "BUDGETS",
    "TakeoverEpisode",
    "TakeoverPoint",
    "run_takeovers",
    "run_takeovers_parallel",
    "summarize_takeovers",
    "takeover_table",
    "write_takeovers",
]


#: How many steps a takeover may play: what the learner's episode has left, or a whole episode.
BUDGETS = ("remaining", "full")


@dataclass(frozen=True)
class TakeoverPoint:
    """One probed state: after ``step`` learner steps the demonstrator took over.

    ``phase``: the demonstrator's phase there; ``success``: it finished the episode;
    ``steps``: how many steps it played (until success or the time limit)."""

    step: int
    phase: str
    success: bool
    steps: int


@dataclass(frozen=True)
class TakeoverEpisode:
    """The learner's episode (``success``, ``steps``) and the takeovers probed along it."""

    skill: str
    seed: int
    success: bool
    steps: int
    points: tuple[TakeoverPoint, ...]

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TakeoverEpisode:
        return cls(
            d["skill"],
            int(d["seed"]),
            bool(d["success"]),
            int(d["steps"]),
            tuple(TakeoverPoint(**p) for p in d["points"]),
        )


def run_takeovers(
    episodes: Sequence[EpisodeSpec],
    policy: Any,
    *,
    every: int,
    max_steps: int = 200,
    n_exec: int | None = None,
    coach: bool = False,
    budget: str = "remaining",
) -> list[TakeoverEpisode]:
    """Run ``episodes`` with ``policy`` (``None``: the demonstrator itself, a sanity row) in this
    process, probing a takeover every ``every`` steps (at steps 0, every, 2 every, ... while the
    learner's episode runs). ``coach``: the coaching demonstrator takes over (DAgger's labeller
    with ``coach=true``). ``budget``: ``"remaining"``, the takeover has the steps the learner's
    episode has left (can it still finish in time?); ``"full"``, a whole ``max_steps`` from the
    probed state (can it recover at all, however late the state?).

    Raises:
        ValueError: ``every < 1`` or another ``budget``.
    """
    if every < 1:
        raise ValueError(
            f"every must be at least 1 (a takeover every N learner steps), got {every}"
        )
    if budget not in BUDGETS:
        raise ValueError(f"budget must be one of {list(BUDGETS)}, got {budget!r}")
    full = budget == "full"
    from mopa_rl.envs.minihab.twin import DemonstratorTwin  # the simulator: imported where used
    from mopa_rl.envs.sim_state import save_state

    twins: dict[str, DemonstratorTwin] = {}
    probed: dict[tuple[str, int], list[TakeoverPoint]] = {}

    def probe(spec: EpisodeSpec, t: int, env: Any, td: Any) -> None:
        if t % every:
            return
        if spec.skill not in twins:
            # with the full budget the twin's time limit lies a whole episode past any probe
            limit = 2 * max_steps if full else max_steps
            twins[spec.skill] = DemonstratorTwin(spec.skill, max_episode_steps=limit, coach=coach)
        out = twins[spec.skill].play(save_state(env), max_steps if full else max_steps - t)
        point = TakeoverPoint(t, out.phase[0], bool(out.success[0]), int(out.steps[0]))
        probed.setdefault((spec.skill, spec.seed), []).append(point)

    try:
        results = run_episodes(
            episodes, policy, max_steps=max_steps, n_exec=n_exec, before_step=probe
        )
    finally:
        for twin in twins.values():
            twin.close()
    return [
        TakeoverEpisode(
            r.skill, r.seed, r.success, r.steps, tuple(probed.get((r.skill, r.seed), ()))
        )
        for r in results
    ]


def _worker(
    spec: PolicySpec, episodes: list[EpisodeSpec], kwargs: dict[str, Any], threads: int
) -> list[TakeoverEpisode]:
    torch.set_num_threads(threads)
    return run_takeovers(episodes, _load_actor(spec, "cpu"), n_exec=spec.n_exec, **kwargs)


def run_takeovers_parallel(
    episodes: Sequence[EpisodeSpec],
    policy_spec: PolicySpec,
    *,
    workers: int,
    every: int,
    max_steps: int = 200,
    coach: bool = False,
    budget: str = "remaining",
) -> list[TakeoverEpisode]:
    """:func:`run_takeovers` over ``workers`` processes (each loads the policy once per task);
    results in the input order."""
    kwargs = {"every": every, "max_steps": max_steps, "coach": coach, "budget": budget}
    if workers <= 1:
        return _worker(policy_spec, list(episodes), kwargs, torch.get_num_threads())
    threads = max(1, (os.cpu_count() or 1) // workers)
    with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
        futures = [
            pool.submit(_worker, policy_spec, task, kwargs, threads)
            for task in _chunks(episodes, workers)
        ]
        done = {(e.skill, e.seed): e for f in futures for e in f.result()}
    return [done[e.skill, e.seed] for e in episodes]


def _rate(outcomes: Iterable[bool]) -> dict[str, Any]:
    xs = [bool(x) for x in outcomes]
    if not xs:
        return {"n": 0, "rate": None, "ci95": None}
    k = sum(xs)
    return {"n": len(xs), "rate": 100.0 * k / len(xs), "ci95": list(wilson_interval(k, len(xs)))}


def summarize_takeovers(
    episodes: Sequence[TakeoverEpisode], *, stretches: int = 4, horizon: int | None = None
) -> dict[str, dict[str, Any]]:
    """Per skill: ``learner`` (its episodes' success), ``takeover`` (all probed states),
    ``takeover_after_failure`` (states of episodes the learner failed), ``by_phase``
    (phase -> rate) and ``by_stretch`` (the probes of the first, second, ... ``stretches``-th of
    ``horizon``, the learner's time limit; default: its longest episode). Every rate is
    ``{"n", "rate" (percent), "ci95"}`` (``rate`` None when n = 0).
    """
    by_skill: dict[str, list[TakeoverEpisode]] = {}
    for e in episodes:
        by_skill.setdefault(e.skill, []).append(e)
    out: dict[str, dict[str, Any]] = {}
    for skill, eps in by_skill.items():
        points = [p for e in eps for p in e.points]
        limit = horizon if horizon is not None else max(e.steps for e in eps)
        phases = sorted({p.phase for p in points})
        width = max(1, -(-limit // stretches))
        out[skill] = {
            "learner": _rate(e.success for e in eps),
            "takeover": _rate(p.success for p in points),
            "takeover_after_failure": _rate(
                p.success for e in eps if not e.success for p in e.points
            ),
            "by_phase": {ph: _rate(p.success for p in points if p.phase == ph) for ph in phases},
            "by_stretch": {
                f"{i * width}-{(i + 1) * width - 1}": _rate(
                    p.success for p in points if i * width <= p.step < (i + 1) * width
                )
                for i in range(stretches)
            },
        }
    return out


def _cell(r: dict[str, Any]) -> str:
    if not r["n"]:
        return "-"
    lo, hi = r["ci95"]
    return f"{r['rate']:.0f}% [{lo:.0f}, {hi:.0f}] (n={r['n']})"


def takeover_table(summary: dict[str, dict[str, Any]]) -> str:
    """A markdown table: one row per skill (learner, takeover, after failure, worst phase)."""
    lines = [
        "| skill | learner | takeover | takeover, failed episodes | weakest phase |",
        "|---|---|---|---|---|",
    ]
    for skill, s in summary.items():
        scored = [(r["rate"], ph, r) for ph, r in s["by_phase"].items() if r["n"]]
        weakest = min(scored, key=lambda x: x[0]) if scored else None
        worst = f"{weakest[1]}: {_cell(weakest[2])}" if weakest else "-"
        row = [skill, _cell(s["learner"]), _cell(s["takeover"])]
        lines.append("| " + " | ".join([*row, _cell(s["takeover_after_failure"]), worst]) + " |")
    return "\n".join(lines) + "\n"


def write_takeovers(
    out_dir: str | Path, episodes: Sequence[TakeoverEpisode], meta: dict[str, Any]
) -> Path:
    """``out_dir/takeover.json`` (meta, per-skill summary, every episode) and ``takeover.md``,
    each written to a temporary file and renamed."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    summary = summarize_takeovers(episodes, horizon=meta.get("max_steps"))
    doc = {**meta, "summary": summary, "episodes": [asdict(e) for e in episodes]}
    for name, text in (
        ("takeover.json", json.dumps(doc, indent=1)),
        ("takeover.md", takeover_table(summary)),
    ):
        tmp = out / f".{name}.tmp"
        tmp.write_text(text)
        tmp.replace(out / name)
    return out / "takeover.json"
