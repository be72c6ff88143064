"""Comparing two evaluations on the same held-out seeds: paired tests and intervals (scipy).

Two policies evaluated with the same protocol see the same episode seeds (:mod:`mopa_rl.splits`),
so their outcomes are paired per (skill, seed). The paired test is McNemar's exact test: under
"no difference", the discordant pairs (one succeeds, the other fails) split 50/50, a binomial
test on them. Fisher's exact test (unpaired, on the 2x2 success counts) and a paired bootstrap
interval of the difference in success rate come with it. :func:`compare` reads two
``episodes.jsonl`` files (what ``scripts/evaluate.py`` writes) and does all of this per skill and
for the suite's macro-average.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import stats

__all__ = [
    "Comparison",
    "compare",
    "compare_files",
    "comparison_table",
    "load_outcomes",
    "mcnemar_exact",
    "merge_outcomes",
]

Outcomes = dict[str, dict[int, bool]]  # skill -> seed -> success


def load_outcomes(path: str | Path) -> Outcomes:
    """``episodes.jsonl`` (or a folder holding one) -> ``{skill: {seed: success}}``.

    Raises:
        FileNotFoundError / ValueError: naming the file and line that is missing or malformed.
    """
    p = Path(path)
    if p.is_dir():
        p = p / "episodes.jsonl"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no episodes.jsonl (the output of scripts/evaluate.py)")
    out: Outcomes = {}
    for n, line in enumerate(p.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            skill, seed, ok = rec["skill"], int(rec["seed"]), bool(rec["success"])
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as err:
            raise ValueError(
                f"{p}:{n}: expected a json object with skill, seed and success ({err})"
            ) from err
        if seed in out.setdefault(skill, {}):
            raise ValueError(f"{p}:{n}: seed {seed} of {skill} appears twice")
        out[skill][seed] = ok
    if not out:
        raise ValueError(f"{p}: no episodes")
    return out


def merge_outcomes(parts: Sequence[tuple[str, Outcomes]]) -> Outcomes:
    """One arm from several evaluations of disjoint skills, e.g. one policy per skill group
    (``[(name, outcomes), ...]``; a skill in two of them is an error naming both)."""
    out: Outcomes = {}
    origin: dict[str, str] = {}
    for name, outcomes in parts:
        for skill, seeds in outcomes.items():
            if skill in out:
                raise ValueError(
                    f"{skill} is evaluated in both {origin[skill]} and {name}; an arm built from "
                    "several evaluations needs each skill in exactly one of them"
                )
            out[skill], origin[skill] = dict(seeds), name
    return out


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value from the discordant counts (A-only and B-only successes)."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    return float(stats.binomtest(only_a, n, 0.5, alternative="two-sided").pvalue)


@dataclass(frozen=True)
class Comparison:
    """A against B on ``n`` shared episodes (rates in percent; ``diff`` = A - B)."""

    name: str
    n: int
    rate_a: float
    rate_b: float
    diff: float
    only_a: int
    only_b: int
    p_mcnemar: float
    p_fisher: float
    ci_low: float
    ci_high: float

    def to_dict(self) -> dict[str, float | int | str]:
        return asdict(self)


def _bootstrap(
    pairs: Mapping[str, tuple[np.ndarray, np.ndarray]], reps: int, rng: np.random.Generator
) -> np.ndarray:
    """Paired bootstrap of the macro difference (seeds resampled within each skill), in percent."""
    diffs = np.zeros(reps)
    for a, b in pairs.values():
        idx = rng.integers(0, len(a), size=(reps, len(a)))
        diffs += (a[idx].mean(1) - b[idx].mean(1)) * 100.0
    return diffs / len(pairs)


def _row(
    name: str,
    pairs: Mapping[str, tuple[np.ndarray, np.ndarray]],
    reps: int,
    rng: np.random.Generator,
) -> Comparison:
    a = np.concatenate([p[0] for p in pairs.values()])
    b = np.concatenate([p[1] for p in pairs.values()])
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    table = [[int(a.sum()), int((~a).sum())], [int(b.sum()), int((~b).sum())]]
    rate_a = float(np.mean([p[0].mean() for p in pairs.values()]) * 100.0)  # macro over skills
    rate_b = float(np.mean([p[1].mean() for p in pairs.values()]) * 100.0)
    lo, hi = np.percentile(_bootstrap(pairs, reps, rng), [2.5, 97.5])
    return Comparison(
        name,
        len(a),
        rate_a,
        rate_b,
        rate_a - rate_b,
        only_a,
        only_b,
        mcnemar_exact(only_a, only_b),
        float(stats.fisher_exact(table).pvalue),
        float(lo),
        float(hi),
    )


def compare(
    a: Outcomes, b: Outcomes, *, reps: int = 10_000, seed: int = 0
) -> tuple[list[Comparison], list[str]]:
    """Per-skill comparisons on the seeds both evaluated, then the macro row ``"MEAN"``.

    Returns the rows and notes (skills only one side evaluated, seeds not shared). Skills with no
    shared seed are left out (and noted); none shared at all is an error.
    """
    rng = np.random.default_rng(seed)
    notes: list[str] = []
    pairs: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    for skill in list(a) + [s for s in b if s not in a]:
        if skill not in a or skill not in b:
            notes.append(f"{skill}: evaluated by {'A' if skill in a else 'B'} only")
            continue
        shared = sorted(set(a[skill]) & set(b[skill]))
        left = len(set(a[skill]) ^ set(b[skill]))
        if left:
            notes.append(f"{skill}: {left} seed(s) not shared, left out")
        if not shared:
            continue
        pairs[skill] = (
            np.array([a[skill][s] for s in shared], dtype=bool),
            np.array([b[skill][s] for s in shared], dtype=bool),
        )
    if not pairs:
        raise ValueError("the two evaluations share no (skill, seed): nothing to compare")
    rows = [_row(skill, {skill: p}, reps, rng) for skill, p in pairs.items()]
    if len(pairs) > 1:
        rows.append(_row("MEAN", pairs, reps, rng))
    return rows, notes


def compare_files(
    a: str | Path | Sequence[str | Path],
    b: str | Path | Sequence[str | Path],
    *,
    reps: int = 10_000,
    seed: int = 0,
) -> tuple[list[Comparison], list[str]]:
    """:func:`compare` on two ``episodes.jsonl`` files (or folders holding them). An arm may be
    a list of files of disjoint skills (one policy per skill group), merged by
    :func:`merge_outcomes`."""
    return compare(_load_arm(a), _load_arm(b), reps=reps, seed=seed)


def _load_arm(paths: str | Path | Sequence[str | Path]) -> Outcomes:
    if isinstance(paths, str | Path):
        return load_outcomes(paths)
    return merge_outcomes([(str(p), load_outcomes(p)) for p in paths])


def comparison_table(rows: Sequence[Comparison], name_a: str = "A", name_b: str = "B") -> str:
    """Markdown: per skill both rates, the difference with its 95% bootstrap interval, the
    discordant pairs and both p-values."""
    lines = [
        f"| skill | n | {name_a} % | {name_b} % | diff (95% CI) | {name_a} only / {name_b} only "
        "| McNemar p | Fisher p |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        short = r.name.split("-v")[0].split("-", 1)[-1]
        lines.append(
            f"| {short} | {r.n} | {r.rate_a:.1f} | {r.rate_b:.1f} | {r.diff:+.1f} "
            f"({r.ci_low:+.1f}, {r.ci_high:+.1f}) | {r.only_a} / {r.only_b} | {r.p_mcnemar:.3g} "
            f"| {r.p_fisher:.3g} |"
        )
    return "\n".join(lines)
