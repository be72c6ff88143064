"""The paper's aggregation: mean/std over runs per skill, macro-average over skills, and the
95% interval beside every rate."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import numpy as np
import pytest

from mopa_rl.eval.intervals import macro_interval, wilson_interval
from mopa_rl.eval.report import (
    EpisodeResult,
    SuiteReport,
    markdown_table,
    summarize,
    write_report,
)


def _results() -> list[EpisodeResult]:
    # skill A: runs succeed 3/4, 2/4, 4/4; skill B: 0/2, 1/2, 2/2
    out = []
    for run, wins in enumerate([3, 2, 4]):
        out += [
            EpisodeResult("MiniHAB-PickApple-v0", run, 100 * run + i, i < wins, 10, float(i))
            for i in range(4)
        ]
    for run, wins in enumerate([0, 1, 2]):
        out += [
            EpisodeResult("MiniHAB-PlaceBowl-v0", run, 100 * run + i, i < wins, 10)
            for i in range(2)
        ]
    return out


def test_summary_matches_numpy() -> None:
    rep = summarize("mopa", _results())
    a, b = rep.skills
    np.testing.assert_allclose(a.runs, [75.0, 50.0, 100.0])
    assert a.mean == pytest.approx(np.mean([75, 50, 100])) and a.std == pytest.approx(
        np.std([75, 50, 100])
    )
    assert b.mean == pytest.approx(50.0) and b.std == pytest.approx(np.std([0, 50, 100]))
    assert rep.mean == pytest.approx((a.mean + b.mean) / 2)  # macro-average over skills
    assert (a.episodes, b.episodes) == (12, 6)
    # Mean return over every episode of the skill (returns 0, 1, 2, 3 in each of the 3 runs).
    assert a.mean_return == pytest.approx(1.5) and b.mean_return == 0.0


def test_missing_skill_is_an_error_not_a_silent_gap() -> None:
    with pytest.raises(ValueError, match="no evaluated episodes for skill"):
        summarize("mopa", _results(), skills=["MiniHAB-PickApple-v0", "MiniHAB-OpenFridge-v0"])


def test_write_report_files(tmp_path: Path) -> None:
    reps = [
        summarize("mopa", _results()),
        summarize(
            "demonstrator", [EpisodeResult(r.skill, r.run, r.seed, True, 5) for r in _results()]
        ),
    ]
    paths = write_report(tmp_path, reps, _results(), {"protocol": {"runs": 3}})
    data = json.loads(paths["json"].read_text())
    assert data["name"] == "mopa" and data["mean"] == pytest.approx(reps[0].mean)
    assert set(data["skills"]) == {"MiniHAB-PickApple-v0", "MiniHAB-PlaceBowl-v0"}
    assert [r["name"] for r in data["rows"]] == ["mopa", "demonstrator"] and data["protocol"] == {
        "runs": 3
    }
    rows = list(csv.DictReader(paths["csv"].open()))
    assert {r["method"] for r in rows} == {"mopa", "demonstrator"} and rows[-1]["skill"] == "MEAN"
    assert float(rows[0]["mean_return"]) == pytest.approx(1.5)
    assert data["skills"]["MiniHAB-PickApple-v0"]["mean_return"] == pytest.approx(1.5)
    assert paths["png"].read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len(paths["episodes"].read_text().splitlines()) == len(_results())
    assert not list(tmp_path.glob("*.tmp*"))


def test_markdown_has_the_paper_layout() -> None:
    table = markdown_table([summarize("mopa", _results())])
    head, _, row = table.splitlines()
    assert head == "| Method | PickApple | PlaceBowl | Mean |"
    (a_lo, a_hi), (b_lo, b_hi) = wilson_interval(9, 12), wilson_interval(3, 6)
    m_lo, m_hi = macro_interval([(9, 12), (3, 6)])
    assert row == (
        f"| mopa | 75.0 ± 20.4 [{a_lo:.0f}, {a_hi:.0f}] | 50.0 ± 40.8 [{b_lo:.0f}, {b_hi:.0f}] "
        f"| 62.5 [{m_lo:.0f}, {m_hi:.0f}] |"
    )


def test_one_run_has_no_spread_but_an_interval() -> None:
    # 4 of 10 episodes in a single run: the table prints no "± 0.0", and the Wilson interval.
    eps = [EpisodeResult("MiniHAB-PickApple-v0", 0, i, i < 4, 10) for i in range(10)]
    rep = summarize("mopa", eps)
    (s,) = rep.skills
    assert s.std is None and (s.successes, s.episodes) == (4, 10)
    assert s.ci95 == pytest.approx(wilson_interval(4, 10)) and rep.ci95 == pytest.approx(s.ci95)
    row = markdown_table([rep]).splitlines()[-1]
    lo, hi = wilson_interval(4, 10)
    assert row == f"| mopa | 40.0 [{lo:.0f}, {hi:.0f}] | 40.0 [{lo:.0f}, {hi:.0f}] |"
    assert "±" not in row


def test_reports_round_trip_and_old_reports_get_intervals(tmp_path: Path) -> None:
    rep = summarize("mopa", _results())
    assert SuiteReport.from_dict(json.loads(json.dumps(rep.to_dict()))) == rep
    paths = write_report(tmp_path, [rep], _results())
    assert SuiteReport.from_dict(json.loads(paths["json"].read_text())) == rep
    # A results.json from before the intervals: no successes / ci95, a zero std for one run.
    old = {
        "name": "old",
        "mean": 40.0,
        "skills": {
            "MiniHAB-PickApple-v0": {"mean": 40.0, "std": 0.0, "runs": [40.0], "episodes": 10}
        },
    }
    back = SuiteReport.from_dict(old)
    (s,) = back.skills
    assert s.std is None and s.successes == 4 and s.ci95 == pytest.approx(wilson_interval(4, 10))
    assert back.ci95 == pytest.approx(wilson_interval(4, 10))
    rows = list(csv.DictReader(paths["csv"].open()))
    assert rows[0]["successes"] == "9" and float(rows[0]["ci_low"]) == pytest.approx(
        rep.skills[0].ci95[0]
    )
