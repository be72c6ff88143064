"""Paired comparison of two evaluations: McNemar's exact test against the binomial sum written
out, Fisher's test, the bootstrap interval, seed pairing and bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from math import comb
from pathlib import Path

import pytest

from mopa_rl.eval.stats import compare, compare_files, load_outcomes, mcnemar_exact

REPO = Path(__file__).resolve().parents[2]


def _mcnemar_by_hand(b: int, c: int) -> float:
    """Two-sided exact McNemar: twice the smaller binomial(n, 1/2) tail, capped at 1."""
    n, k = b + c, min(b, c)
    tail = sum(comb(n, i) for i in range(k + 1)) / 2**n
    return min(1.0, 2 * tail)


@pytest.mark.parametrize(("b", "c"), [(0, 0), (1, 0), (7, 2), (3, 12), (10, 10), (0, 9)])
def test_mcnemar_matches_the_binomial_sum(b: int, c: int) -> None:
    assert mcnemar_exact(b, c) == pytest.approx(_mcnemar_by_hand(b, c), rel=1e-9, abs=1e-12)


def _write(path: Path, outcomes: dict[str, dict[int, bool]]) -> Path:
    lines = [
        json.dumps({"skill": k, "run": 0, "seed": s, "success": ok, "steps": 1})
        for k, seeds in outcomes.items()
        for s, ok in seeds.items()
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_pairs_on_shared_seeds_per_skill_and_for_the_mean(tmp_path: Path) -> None:
    # Pick: A wins 6 discordant pairs, B 1, on seeds 0..9; seed 10 only A has (left out).
    a_pick = {s: s < 7 for s in range(11)}
    b_pick = {s: s in (0, 7) for s in range(10)}
    a = {"MiniHAB-PickApple-v0": a_pick, "MiniHAB-PlaceBowl-v0": {0: True, 1: False}}
    b = {"MiniHAB-PickApple-v0": b_pick, "MiniHAB-PlaceBowl-v0": {0: True, 1: True}}
    rows, notes = compare(a, b, reps=2000)
    pick, place, mean = rows
    assert (pick.n, pick.only_a, pick.only_b) == (10, 6, 1)
    assert pick.rate_a == pytest.approx(70.0) and pick.rate_b == pytest.approx(20.0)
    assert pick.p_mcnemar == pytest.approx(_mcnemar_by_hand(6, 1))
    assert pick.ci_low < pick.diff < pick.ci_high and pick.ci_low > 0  # 6 vs 1: clearly positive
    assert (place.only_a, place.only_b) == (0, 1)
    assert mean.name == "MEAN" and mean.n == 12 and (mean.only_a, mean.only_b) == (6, 2)
    assert mean.rate_a == pytest.approx((70 + 50) / 2) and mean.rate_b == pytest.approx(60.0)
    assert mean.p_mcnemar == pytest.approx(_mcnemar_by_hand(6, 2))
    assert any("1 seed(s) not shared" in n for n in notes)
    again, _ = compare(a, b, reps=2000)
    assert again == rows  # the bootstrap is seeded
    fa, fb = _write(tmp_path / "a.jsonl", a), _write(tmp_path / "b.jsonl", b)
    assert compare_files(fa, fb, reps=2000)[0] == rows
    out = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "compare.py"),
            str(fa),
            str(fb),
            "--names",
            "X",
            "Y",
        ],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "| PickApple | 10 | 70.0 | 20.0 | +50.0" in out and "X only / Y only" in out


def test_bad_input_names_the_file_and_line(tmp_path: Path) -> None:
    with pytest.raises(FileNotFoundError, match=r"no episodes\.jsonl"):
        load_outcomes(tmp_path)
    bad = tmp_path / "episodes.jsonl"
    bad.write_text('{"skill": "x", "seed": 1, "success": true}\n{"skill": "x"}\n')
    with pytest.raises(ValueError, match=r"episodes\.jsonl:2: expected a json object"):
        load_outcomes(bad)
    bad.write_text('{"skill": "x", "seed": 1, "success": true}\n' * 2)
    with pytest.raises(ValueError, match="seed 1 of x appears twice"):
        load_outcomes(bad)
    with pytest.raises(ValueError, match="share no"):
        compare({"x": {1: True}}, {"x": {2: True}})


def test_an_arm_from_several_evaluations_of_disjoint_skills(tmp_path: Path) -> None:
    # One policy per skill group: A's Pick and Place evaluations merge into one arm, compared with
    # B's single suite evaluation exactly as if A had been one file.
    a = {
        "MiniHAB-PickApple-v0": {0: True, 1: True, 2: False},
        "MiniHAB-PlaceBowl-v0": {0: False, 1: True},
    }
    b = {
        "MiniHAB-PickApple-v0": {0: False, 1: True, 2: False},
        "MiniHAB-PlaceBowl-v0": {0: True, 1: True},
    }
    whole = compare(a, b, reps=500)[0]
    pick = _write(tmp_path / "pick.jsonl", {"MiniHAB-PickApple-v0": a["MiniHAB-PickApple-v0"]})
    place = _write(tmp_path / "place.jsonl", {"MiniHAB-PlaceBowl-v0": a["MiniHAB-PlaceBowl-v0"]})
    fb = _write(tmp_path / "b.jsonl", b)
    assert compare_files([pick, place], fb, reps=500)[0] == whole
    out = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "compare.py"), f"{pick}+{place}", str(fb)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "| MEAN | 5 | 58.3 | 66.7 |" in out
    with pytest.raises(
        ValueError, match=r"PickApple-v0 is evaluated in both .*pick\.jsonl and .*b\.jsonl"
    ):
        compare_files([pick, fb], fb)
