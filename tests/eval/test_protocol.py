"""The evaluation plan: held-out seeds per run, never a demo seed; bad requests refused."""

from __future__ import annotations

import pytest

from mopa_rl.eval.protocol import episode_plan
from mopa_rl.eval.runner import EpisodeSpec, _chunks
from mopa_rl.splits import split_of


def test_plan_uses_disjoint_held_out_seeds_per_run() -> None:
    plan = episode_plan(["A-v0", "B-v0"], runs=3, episodes=4, videos=2)
    assert len(plan) == 2 * 3 * 4
    assert all(split_of(e.seed) == "eval" for e in plan)
    runs = {r: {e.seed for e in plan if e.run == r and e.skill == "A-v0"} for r in range(3)}
    assert all(len(s) == 4 for s in runs.values())
    assert runs[0].isdisjoint(runs[1]) and runs[1].isdisjoint(runs[2])
    # same seeds for every skill (skills mix their own id into the episode RNG)
    assert [e.seed for e in plan if e.skill == "A-v0"] == [
        e.seed for e in plan if e.skill == "B-v0"
    ]
    assert [e.video for e in plan if e.skill == "A-v0"][:5] == [True, True, False, False, False]


def test_plan_is_reproducible_and_checked() -> None:
    assert episode_plan(["A-v0"], 2, 3) == episode_plan(["A-v0"], 2, 3)
    with pytest.raises(ValueError, match="runs and episodes must be >= 1"):
        episode_plan(["A-v0"], 0, 3)


def test_work_is_split_by_skill_across_workers() -> None:
    eps = [EpisodeSpec(s, 0, i) for s in ("A", "B") for i in range(5)]
    tasks = _chunks(eps, workers=2)
    assert len(tasks) == 4 and all(len({e.skill for e in t}) == 1 for t in tasks)
    assert sorted(e.seed for t in tasks for e in t) == sorted(e.seed for e in eps)
