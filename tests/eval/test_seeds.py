"""A seed set's report: the mean and spread over training seeds against an independent
computation on hand-built episodes, the per-seed folders and rows, and refusals."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

import pytest

from mopa_rl.eval.intervals import wilson_interval
from mopa_rl.eval.report import EpisodeResult, SuiteReport, summarize, write_report
from mopa_rl.eval.seeds import aggregate_seeds, evaluate_seed_set
from mopa_rl.eval.stats import load_arm

PICK, PLACE = "MiniHAB-PickApple-v0", "MiniHAB-PlaceBowl-v0"
# Training seed -> skill -> successes in each of 2 runs of 5 episodes.
WINS = {
    0: {PICK: (3, 4), PLACE: (1, 1)},
    1: {PICK: (5, 5), PLACE: (0, 2)},
    4: {PICK: (2, 3), PLACE: (4, 5)},
}
EPISODES = 5


def _episodes(seed: int) -> list[EpisodeResult]:
    return [
        EpisodeResult(skill, run, 1_000_000_000 + run * 100_000 + i, i < wins, 7)
        for skill, per_run in WINS[seed].items()
        for run, wins in enumerate(per_run)
        for i in range(EPISODES)
    ]


def test_aggregate_matches_an_independent_computation() -> None:
    reports = {seed: summarize(f"s{seed}", _episodes(seed)) for seed in WINS}
    agg = aggregate_seeds("mopa", reports)
    macros = []
    for skill_i, skill in enumerate((PICK, PLACE)):
        # a seed's rate of a skill: the mean over its runs of the run's success rate
        rates = [statistics.mean(100 * w / EPISODES for w in WINS[s][skill]) for s in sorted(WINS)]
        got = agg.skills[skill_i]
        assert got.skill == skill
        assert got.mean == pytest.approx(statistics.mean(rates))
        assert got.std == pytest.approx(statistics.stdev(rates))  # sample std over seeds
        assert got.runs == pytest.approx(rates)
        k = sum(sum(WINS[s][skill]) for s in WINS)
        assert (got.successes, got.episodes) == (k, len(WINS) * 2 * EPISODES)
        assert got.ci95 == pytest.approx(wilson_interval(k, len(WINS) * 2 * EPISODES))
        macros.append(rates)
    per_seed_macro = [statistics.mean(pair) for pair in zip(*macros, strict=True)]
    assert agg.mean == pytest.approx(statistics.mean(per_seed_macro))
    assert agg.std == pytest.approx(statistics.stdev(per_seed_macro))
    one = aggregate_seeds("mopa", {0: reports[0]})
    assert one.std is None and all(s.std is None for s in one.skills)  # one seed: no spread


def test_aggregate_refuses_seeds_of_different_skills() -> None:
    with pytest.raises(ValueError, match="no per-seed reports"):
        aggregate_seeds("x", {})
    only_pick = summarize("p", [e for e in _episodes(1) if e.skill == PICK])
    with pytest.raises(ValueError, match=r"seed 1 evaluated \['MiniHAB-PickApple-v0'\]"):
        aggregate_seeds("x", {0: summarize("a", _episodes(0)), 1: only_pick})


def _fake_evaluate(policy: int, out: Path, name: str) -> tuple[SuiteReport, dict[str, Path]]:
    """An evaluation whose "policy" is the training seed whose hand-built episodes it returns."""
    eps = _episodes(policy)
    report = summarize(name, eps)
    return report, write_report(out, [report], eps, {"protocol": {"split": "val"}})


def test_evaluate_seed_set_writes_per_seed_folders_and_the_aggregate(tmp_path: Path) -> None:
    agg, per_seed, episodes = evaluate_seed_set(
        {s: s for s in WINS}, _fake_evaluate, out_dir=tmp_path, name="mopa", extra={"k": 1}
    )
    for seed in WINS:
        assert (tmp_path / f"seed_{seed}" / "results.json").is_file()
    data = json.loads((tmp_path / "results.json").read_text())
    assert data["name"] == "mopa, mean ± sd over 3 training seeds" and data["k"] == 1
    assert data["mean"] == pytest.approx(agg.mean) and data["std"] == pytest.approx(agg.std)
    assert [r["name"] for r in data["rows"]][1:] == [f"mopa (seed {s})" for s in sorted(WINS)]
    assert data["seed_set"]["seeds"] == sorted(WINS)
    assert data["seed_set"]["per_seed_mean"] == {str(s): per_seed[s].mean for s in WINS}
    assert SuiteReport.from_dict(data) == agg  # results.json round-trips
    assert {e.train_seed for e in episodes} == set(WINS)
    arm = load_arm(tmp_path)  # the episodes pair per training seed in compare.py
    assert arm.train_seeds == sorted(WINS) and arm.split == "val"
    assert arm.runs[4][PLACE][1_000_100_003] is True and arm.runs[1][PLACE][1_000_000_000] is False
    assert "± " in (tmp_path / "results.md").read_text()


def test_seeds_on_different_episodes_are_refused(tmp_path: Path) -> None:
    def shifted(policy: int, out: Path, name: str) -> tuple[SuiteReport, dict[str, Path]]:
        eps = [
            EpisodeResult(e.skill, e.run, e.seed + policy, e.success, e.steps) for e in _episodes(0)
        ]
        report = summarize(name, eps)
        return report, write_report(out, [report], eps)

    with pytest.raises(ValueError, match="training seed 1 was evaluated on other episodes"):
        evaluate_seed_set({0: 0, 1: 1}, shifted, out_dir=tmp_path, name="m")
    assert not (tmp_path / "results.json").exists()  # nothing half-written at the top
