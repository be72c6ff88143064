"""Paired comparison of two evaluations: McNemar's exact test against the binomial sum written
out, Fisher's test, the bootstrap interval, seed pairing, seed sets (K vs K), split refusals and
bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from math import comb
from pathlib import Path

import pytest

from mopa_rl.eval.stats import Arm, compare, compare_files, load_arm, load_outcomes, mcnemar_exact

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
    with pytest.raises(
        ValueError, match=r"PickApple-v0: the evaluations ran different episode seeds"
    ):
        compare(a, b, reps=10)
    rows, notes = compare(a, b, reps=2000, shared_only=True)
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
    again, _ = compare(a, b, reps=2000, shared_only=True)
    assert again == rows  # the bootstrap is seeded
    fa, fb = _write(tmp_path / "a.jsonl", a), _write(tmp_path / "b.jsonl", b)
    assert compare_files(fa, fb, reps=2000, shared_only=True)[0] == rows
    out = subprocess.run(
        [
            sys.executable,
            str(REPO / "scripts" / "compare.py"),
            str(fa),
            str(fb),
            "--names",
            "X",
            "Y",
            "--shared-only",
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
    with pytest.raises(
        ValueError, match=r"x: the evaluations ran different episode seeds \(A: 1, B: 1"
    ):
        compare({"x": {1: True}}, {"x": {2: True}})
    with pytest.raises(ValueError, match="share no"):
        compare({"x": {1: True}}, {"x": {2: True}}, shared_only=True)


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


def _write_set(path: Path, runs: dict[int, dict[str, dict[int, bool]]]) -> Path:
    """An episodes.jsonl of a seed set: every episode with its training seed."""
    lines = [
        json.dumps({"skill": k, "run": 0, "seed": s, "success": ok, "steps": 1, "train_seed": t})
        for t, outcomes in runs.items()
        for k, seeds in outcomes.items()
        for s, ok in seeds.items()
    ]
    path.write_text("\n".join(lines) + "\n")
    return path


VAL = 1_000_000_000  # the first validation seed
PICK = "MiniHAB-PickApple-v0"


def _set(wins: dict[int, list[int]], episodes: int = 10) -> dict[int, dict[str, dict[int, bool]]]:
    """Training seed -> {PICK: {episode seed: success}}, success on the listed episode indices."""
    return {t: {PICK: {VAL + i: i in won for i in range(episodes)}} for t, won in wins.items()}


def test_seed_sets_pair_seed_by_seed_with_a_pooled_mcnemar_and_welch(tmp_path: Path) -> None:
    from scipy import stats as st

    a = _set({0: [0, 1, 2, 3, 4, 5], 1: [0, 1, 2, 3, 4, 5, 6, 7], 2: [0, 1, 2, 3, 4]})
    b = _set({5: [0, 1, 2], 6: [1, 2, 3, 4, 9], 7: [0]})
    fa, fb = _write_set(tmp_path / "a.jsonl", a), _write_set(tmp_path / "b.jsonl", b)
    rows, _ = compare_files(fa, fb, reps=500)
    pick = rows[0]
    # Seed pairs by rank: (0, 5), (1, 6), (2, 7); discordant counts pooled over the pairs.
    only_a = sum(
        a[ta][PICK][s] and not b[tb][PICK][s]
        for ta, tb in ((0, 5), (1, 6), (2, 7))
        for s in a[ta][PICK]
    )
    only_b = sum(
        b[tb][PICK][s] and not a[ta][PICK][s]
        for ta, tb in ((0, 5), (1, 6), (2, 7))
        for s in a[ta][PICK]
    )
    assert (pick.n, pick.only_a, pick.only_b, pick.k_a, pick.k_b) == (30, only_a, only_b, 3, 3)
    assert pick.p_mcnemar == pytest.approx(_mcnemar_by_hand(only_a, only_b))
    rates_a, rates_b = [60.0, 80.0, 50.0], [30.0, 50.0, 10.0]
    assert pick.rate_a == pytest.approx(sum(rates_a) / 3) and pick.rate_b == pytest.approx(30.0)
    # Welch's t-test on the per-seed rates, written out.
    va, vb = st.tvar(rates_a) / 3, st.tvar(rates_b) / 3
    t = (sum(rates_a) / 3 - sum(rates_b) / 3) / (va + vb) ** 0.5
    dof = (va + vb) ** 2 / (va**2 / 2 + vb**2 / 2)
    assert pick.p_seeds == pytest.approx(2 * st.t.sf(abs(t), dof))
    assert "pooled" in pick.test and "Welch" in pick.test
    out = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "compare.py"), str(fa), str(fb)],
        capture_output=True,
        text=True,
        check=True,
    ).stdout
    assert "Welch" in out and "3 vs 3 seeds" in out
    # One evaluation against a seed set: the single run meets each of the three seeds.
    single = {PICK: a[0][PICK]}
    rows1, _ = compare(single, load_arm(fb), reps=200)
    assert (rows1[0].n, rows1[0].k_a, rows1[0].k_b, rows1[0].p_seeds) == (30, 1, 3, None)
    with pytest.raises(ValueError, match="seed sets are paired seed by seed"):
        compare(load_arm(fa), Arm({5: b[5], 6: b[6]}, "val"))


def test_mismatched_splits_are_refused(tmp_path: Path) -> None:
    val = _write(tmp_path / "val.jsonl", {PICK: {VAL: True, VAL + 1: False}})
    test = _write(tmp_path / "test.jsonl", {PICK: {900_000_000: True, 900_000_001: True}})
    with pytest.raises(ValueError, match=r"on the val split and B .* on the test split"):
        compare_files(val, test)
    proc = subprocess.run(
        [sys.executable, str(REPO / "scripts" / "compare.py"), str(val), str(test)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 2 and "same split" in proc.stderr and "Traceback" not in proc.stderr
    # A file that mixes splits, and a results.json that disagrees with the seeds.
    mixed = _write(tmp_path / "mixed.jsonl", {PICK: {VAL: True, 900_000_000: True}})
    with pytest.raises(ValueError, match=r"several splits \['test', 'val'\]"):
        load_arm(mixed)
    folder = tmp_path / "ev"
    folder.mkdir()
    _write(folder / "episodes.jsonl", {PICK: {VAL: True}})
    (folder / "results.json").write_text(json.dumps({"protocol": {"split": "test"}}))
    with pytest.raises(
        ValueError, match=r"its seeds are val seeds but .*results\.json says split='test'"
    ):
        load_arm(folder)
    # Different episode seeds on the same split: refused unless asked to pair on the shared ones.
    other = _write(tmp_path / "other.jsonl", {PICK: {VAL: True, VAL + 2: False}})
    with pytest.raises(ValueError, match="different episode seeds"):
        compare_files(val, other)
    assert compare_files(val, other, shared_only=True)[0][0].n == 1
