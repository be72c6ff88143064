"""The takeover diagnostic: its summary against hand counts, its files, and, in the simulator, that
probing leaves the learner's episodes as they were and that the demonstrator, taking over from its
own states, finishes as it would have."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch

from mopa_rl.eval.runner import EpisodeSpec, PolicySpec, run_episodes
from mopa_rl.eval.takeover import (
    TakeoverEpisode,
    TakeoverPoint,
    run_takeovers,
    run_takeovers_parallel,
    summarize_takeovers,
    takeover_table,
    write_takeovers,
)
from mopa_rl.models import MLPConfig, PolicyConfig, make_policy
from mopa_rl.normalization import NormStats

PICK, OPEN = "MiniHAB-PickApple-v0", "MiniHAB-OpenDrawer-v0"


def _episodes() -> list[TakeoverEpisode]:
    P = TakeoverPoint
    return [
        # a failed Pick episode: the demonstrator recovers from the first two states only
        TakeoverEpisode(PICK, 1, False, 80, (P(0, "drive", True, 60), P(20, "drive", True, 45),
                                             P(40, "descend", False, 40), P(60, "lift", False, 20))),
        # a successful one: every takeover succeeds
        TakeoverEpisode(PICK, 2, True, 30, (P(0, "drive", True, 28), P(20, "descend", True, 9))),
        TakeoverEpisode(OPEN, 1, False, 80, (P(0, "reach", False, 80),)),
    ]  # fmt: skip


def test_the_summary_counts_each_rate_from_the_probes_it_names() -> None:
    s = summarize_takeovers(_episodes(), stretches=4)
    pick = s[PICK]
    assert (pick["learner"]["n"], pick["learner"]["rate"]) == (2, 50.0)
    assert (pick["takeover"]["n"], pick["takeover"]["rate"]) == (6, 400 / 6)
    # only the failed episode's four probes, two of which recover
    assert (pick["takeover_after_failure"]["n"], pick["takeover_after_failure"]["rate"]) == (
        4,
        50.0,
    )
    assert {ph: (r["n"], r["rate"]) for ph, r in pick["by_phase"].items()} == {
        "descend": (2, 50.0),
        "drive": (3, 100.0),
        "lift": (1, 0.0),
    }
    # horizon 80 (the longest episode) in four stretches of 20 steps
    assert {k: r["n"] for k, r in pick["by_stretch"].items()} == {
        "0-19": 2, "20-39": 2, "40-59": 1, "60-79": 1,
    }  # fmt: skip
    assert (
        pick["by_stretch"]["20-39"]["rate"] == 100.0 and pick["by_stretch"]["40-59"]["rate"] == 0.0
    )
    lo, hi = pick["takeover"]["ci95"]
    assert 0 < lo < 400 / 6 < hi < 100  # a Wilson interval around the rate
    # against the time limit instead: stretches of 50 steps
    limit = summarize_takeovers(_episodes(), stretches=4, horizon=200)[PICK]["by_stretch"]
    assert {k: r["n"] for k, r in limit.items()} == {
        "0-49": 5,
        "50-99": 1,
        "100-149": 0,
        "150-199": 0,
    }
    drawer = s[OPEN]
    assert drawer["takeover"]["rate"] == 0.0 and drawer["by_stretch"]["20-39"] == {
        "n": 0, "rate": None, "ci95": None,
    }  # fmt: skip


def test_the_table_names_each_skill_and_its_weakest_phase() -> None:
    table = takeover_table(summarize_takeovers(_episodes()))
    rows = table.strip().splitlines()
    assert len(rows) == 4 and rows[2].startswith(f"| {PICK} | 50% ")
    assert "lift: 0% [" in rows[2] and "(n=4)" in rows[2]  # after failure: 4 probes
    assert rows[3].startswith(f"| {OPEN} | 0% ") and "reach: 0%" in rows[3]


def test_the_files_hold_every_probe_and_are_written_whole(tmp_path: Path) -> None:
    episodes = _episodes()
    path = write_takeovers(tmp_path / "t", episodes, {"every": 20})
    doc = json.loads(path.read_text())
    assert doc["every"] == 20 and set(doc["summary"]) == {PICK, OPEN}
    assert [TakeoverEpisode.from_dict(d) for d in doc["episodes"]] == episodes
    assert (tmp_path / "t" / "takeover.md").read_text() == takeover_table(doc["summary"])
    assert sorted(p.name for p in (tmp_path / "t").iterdir()) == ["takeover.json", "takeover.md"]


def test_a_takeover_needs_a_positive_interval() -> None:
    with pytest.raises(ValueError, match=r"every must be at least 1.*got 0"):
        run_takeovers([EpisodeSpec(PICK, 0, 1)], None, every=0)


@pytest.mark.sim
def test_the_demonstrator_taking_over_from_its_own_states_finishes_as_it_did() -> None:
    # The demonstrator is deterministic, so from its own (restored) states it finishes the same
    # episode: same outcome, and the steps left are the steps it had left.
    (ep,) = run_takeovers([EpisodeSpec(PICK, 0, 11)], None, every=15, max_steps=120)
    assert ep.success and ep.steps < 120
    assert [p.step for p in ep.points] == list(range(0, ep.steps, 15))
    assert all(p.success and p.step + p.steps == ep.steps for p in ep.points), ep
    assert ep.points[0].phase != ep.points[-1].phase  # the phase machine moved on


@pytest.mark.sim
@pytest.mark.slow
def test_a_full_budget_separates_recovering_from_finishing_in_time() -> None:
    # A time limit 5 steps short of what the demonstrator needs (101 steps on this seed): from
    # its own states it can never finish in time, but with a whole episode from any state after
    # the first it does (91 steps from step 10 = the 101 it needs).
    spec = [EpisodeSpec(PICK, 0, 11)]
    (short,) = run_takeovers(spec, None, every=10, max_steps=96)
    (full,) = run_takeovers(spec, None, every=10, max_steps=96, budget="full")
    assert not short.success and not any(p.success for p in short.points)
    assert [p.success for p in full.points] == [False] + [True] * 9
    assert [p.steps for p in full.points[1:]] == [101 - p.step for p in full.points[1:]]
    with pytest.raises(ValueError, match="budget must be one of"):
        run_takeovers(spec, None, every=10, budget="all")


def _state_mlp_dir(path: Path) -> Path:
    g = torch.Generator().manual_seed(3)
    stats = {
        "state": NormStats(torch.randn(42, generator=g), torch.rand(42, generator=g) + 0.5,
                           -torch.ones(42), torch.ones(42)),
        "action": NormStats(torch.zeros(11), torch.full((11,), 0.5), -torch.ones(11),
                            torch.ones(11)),
    }  # fmt: skip
    torch.manual_seed(0)
    cfg = PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=32, depth=2))
    make_policy(cfg, norm_stats=stats).save(path)
    return path


@pytest.mark.sim
@pytest.mark.slow
def test_probing_leaves_the_learners_episodes_as_an_evaluation_runs_them(tmp_path: Path) -> None:
    from mopa_rl.models import load_policy

    ckpt = _state_mlp_dir(tmp_path / "ckpt")
    episodes = [EpisodeSpec(OPEN, 0, 11), EpisodeSpec(OPEN, 0, 12)]
    probed = run_takeovers_parallel(
        episodes, PolicySpec("checkpoint", str(ckpt)), workers=1, every=10, max_steps=25
    )
    plain = run_episodes(episodes, load_policy(ckpt).eval(), max_steps=25)
    assert [(e.seed, e.success, e.steps) for e in probed] == [
        (r.seed, r.success, r.steps) for r in plain
    ]
    for (
        e
    ) in probed:  # probes at 0, 10, 20 of a 25-step episode, each played to the limit or success
        assert [p.step for p in e.points] == [0, 10, 20]
        assert all(1 <= p.steps <= 25 - p.step for p in e.points)
