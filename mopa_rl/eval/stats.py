"""Comparing two evaluations on the same held-out seeds: paired tests and intervals (scipy).

Two policies evaluated with the same protocol see the same episode seeds (:mod:`mopa_rl.splits`),
so their outcomes are paired per (skill, seed). The paired test is McNemar's exact test: under
"no difference", the discordant pairs (one succeeds, the other fails) split 50/50, a binomial
test on them. Fisher's exact test (unpaired, on the 2x2 success counts) and a paired bootstrap
interval of the difference in success rate come with it. :func:`compare` reads two
``episodes.jsonl`` files (what ``scripts/evaluate.py`` writes) and does all of this per skill and
for the suite's macro-average.

Seed sets (``scripts/evaluate.py`` on a ``train.py 'seeds=[...]'`` run; each episode record has
its ``train_seed``): an arm holds K training seeds. Two arms of K seeds each are paired seed by
seed (the i-th smallest training seed of A with the i-th of B) and episode by episode, and the
tests are (1) the exact McNemar test on the pooled (seed pair, episode) pairs (a stratified test:
each pair shares its episode), and (2) Welch's t-test on the K per-seed rates of each arm, which
also counts the spread between training runs (conservative with few seeds). The bootstrap
resamples episodes (shared by both arms) and, within each arm, training seeds. An arm of one
evaluation against an arm of K seeds is paired with each of the K (the single arm repeated).

Comparisons are refused across splits (a val evaluation against a test one) and, unless
``shared_only``, between evaluations of different episode seeds.
"""

from __future__ import annotations

import json
import math
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from scipy import stats

from mopa_rl.splits import split_of

__all__ = [
    "Arm",
    "Comparison",
    "compare",
    "compare_files",
    "comparison_table",
    "load_arm",
    "load_outcomes",
    "mcnemar_exact",
    "merge_arms",
    "merge_outcomes",
]

Outcomes = dict[str, dict[int, bool]]  # skill -> seed -> success


@dataclass(frozen=True)
class Arm:
    """One side of a comparison: ``{training seed (None: a single run): {skill: {episode seed:
    success}}}``, the split its episode seeds lie in and where it was read from."""

    runs: dict[int | None, Outcomes]
    split: str
    source: str = ""

    @classmethod
    def of(cls, outcomes: Outcomes | Arm, source: str = "") -> Arm:
        """An :class:`Arm` as it is, or one evaluation's outcomes as a one-run arm."""
        if isinstance(outcomes, Arm):
            return outcomes
        return cls({None: dict(outcomes)}, _split_of_outcomes(outcomes, source), source)

    @property
    def train_seeds(self) -> list[int | None]:
        return sorted(self.runs, key=lambda s: -1 if s is None else s)


def _split_of_outcomes(outcomes: Outcomes, source: str) -> str:
    splits = {split_of(seed) for seeds in outcomes.values() for seed in seeds}
    if len(splits) != 1:
        raise ValueError(
            f"{source or 'an arm'}: its episode seeds lie in several splits {sorted(splits)}; an "
            "evaluation runs on one (val or test)"
        )
    return splits.pop()


def _episodes_file(path: str | Path) -> Path:
    p = Path(path)
    if p.is_dir():
        p = p / "episodes.jsonl"
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no episodes.jsonl (the output of scripts/evaluate.py)")
    return p


def load_arm(path: str | Path) -> Arm:
    """``episodes.jsonl`` (or a folder holding one) -> an :class:`Arm`, one run per training seed.

    The split comes from the episode seeds and must agree with the ``protocol.split`` of a
    ``results.json`` beside the file (when there is one).

    Raises:
        FileNotFoundError / ValueError: naming the file and line that is missing or malformed,
            or an episode seen twice.
    """
    p = _episodes_file(path)
    runs: dict[int | None, Outcomes] = {}
    for n, line in enumerate(p.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
            skill, seed, ok = rec["skill"], int(rec["seed"]), bool(rec["success"])
            train_seed = rec.get("train_seed")
            train_seed = None if train_seed is None else int(train_seed)
        except (json.JSONDecodeError, KeyError, TypeError, ValueError, AttributeError) as err:
            raise ValueError(
                f"{p}:{n}: expected a json object with skill, seed and success ({err})"
            ) from err
        per_skill = runs.setdefault(train_seed, {}).setdefault(skill, {})
        if seed in per_skill:
            of = "" if train_seed is None else f" (training seed {train_seed})"
            raise ValueError(f"{p}:{n}: seed {seed} of {skill}{of} appears twice")
        per_skill[seed] = ok
    if not runs:
        raise ValueError(f"{p}: no episodes")
    if None in runs and len(runs) > 1:
        raise ValueError(f"{p}: some episodes carry a train_seed and some do not")
    splits = {_split_of_outcomes(o, str(p)) for o in runs.values()}
    if len(splits) != 1:
        raise ValueError(f"{p}: training seeds evaluated on different splits {sorted(splits)}")
    split = splits.pop()
    recorded = _recorded_split(p.parent / "results.json")
    if recorded is not None and recorded != split:
        raise ValueError(
            f"{p}: its seeds are {split} seeds but {p.parent / 'results.json'} says split={recorded!r}"
        )
    return Arm(runs, split, str(p))


def _recorded_split(results: Path) -> str | None:
    if not results.is_file():
        return None
    try:
        protocol = json.loads(results.read_text()).get("protocol", {})
    except json.JSONDecodeError as err:
        raise ValueError(f"{results}: not valid json ({err})") from err
    return protocol.get("split") if isinstance(protocol, dict) else None


def load_outcomes(path: str | Path) -> Outcomes:
    """``episodes.jsonl`` of one evaluation (no training seeds) -> ``{skill: {seed: success}}``.

    Raises:
        ValueError: the file is a seed set's (use :func:`load_arm`), or malformed.
    """
    arm = load_arm(path)
    if list(arm.runs) != [None]:
        raise ValueError(f"{arm.source}: a seed set's episodes ({arm.train_seeds}); use load_arm")
    return arm.runs[None]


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


def merge_arms(arms: Sequence[Arm]) -> Arm:
    """:func:`merge_outcomes` for arms: the same training seeds and split in every part."""
    seeds = arms[0].train_seeds
    for arm in arms[1:]:
        if arm.train_seeds != seeds:
            raise ValueError(
                f"{arm.source} has training seeds {arm.train_seeds}, {arms[0].source} {seeds}: "
                "an arm built from several evaluations needs the same seeds in each"
            )
        if arm.split != arms[0].split:
            raise ValueError(
                f"{arm.source} is on the {arm.split} split, {arms[0].source} on {arms[0].split}"
            )
    runs = {k: merge_outcomes([(a.source, a.runs[k]) for a in arms]) for k in seeds}
    return Arm(runs, arms[0].split, "+".join(a.source for a in arms))


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p-value from the discordant counts (A-only and B-only successes)."""
    n = only_a + only_b
    if n == 0:
        return 1.0
    return float(stats.binomtest(only_a, n, 0.5, alternative="two-sided").pvalue)


@dataclass(frozen=True)
class Comparison:
    """A against B on ``n`` paired episodes (rates in percent; ``diff`` = A - B).

    With seed sets, ``n`` counts (training-seed pair, episode) pairs, ``rate_*`` is the mean over
    the arm's seeds, ``k_*`` its number of seeds, ``p_seeds`` Welch's test on the per-seed rates
    (None unless both arms have at least two seeds) and ``test`` names the tests used."""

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
    k_a: int = 1
    k_b: int = 1
    p_seeds: float | None = None
    test: str = "exact McNemar, paired on episode seeds"

    def to_dict(self) -> dict[str, float | int | str | None]:
        return asdict(self)


#: One skill of a comparison: A's (K_a, E) and B's (K_b, E) success matrices on shared episodes.
Pair = tuple[np.ndarray, np.ndarray]


def _bootstrap(pairs: Mapping[str, Pair], reps: int, rng: np.random.Generator) -> np.ndarray:
    """Bootstrap of the macro difference in percent: episodes resampled within each skill (the
    same draw for both arms: they are paired), training seeds resampled within each arm."""
    diffs = np.zeros(reps)
    for a, b in pairs.values():
        idx = rng.integers(0, a.shape[1], size=(reps, a.shape[1]))
        diffs += (_resampled_rate(a, idx, rng) - _resampled_rate(b, idx, rng)) * 100.0
    return diffs / len(pairs)


def _resampled_rate(m: np.ndarray, idx: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(reps,) rates of ``m`` (K, E) at episode draws ``idx`` (reps, E) and, for K > 1, a draw
    of K training seeds with replacement per repetition."""
    per_seed = m[:, idx].mean(axis=2)  # (K, reps)
    if m.shape[0] == 1:
        return per_seed[0]
    pick = rng.integers(0, m.shape[0], size=(m.shape[0], idx.shape[0]))  # (K, reps)
    return np.take_along_axis(per_seed, pick, axis=0).mean(axis=0)


def _welch(a: np.ndarray, b: np.ndarray) -> float | None:
    """Welch's t-test on per-seed rates; None with fewer than two seeds on a side or no spread."""
    if len(a) < 2 or len(b) < 2:
        return None
    p = float(stats.ttest_ind(a, b, equal_var=False).pvalue)
    return None if math.isnan(p) else p


def _row(name: str, pairs: Mapping[str, Pair], reps: int, rng: np.random.Generator) -> Comparison:
    k_a, k_b = (next(iter(pairs.values()))[i].shape[0] for i in (0, 1))
    k = max(k_a, k_b)
    # Seed pairs: the i-th seed of A with the i-th of B; a one-run arm is repeated.
    a = np.concatenate([np.broadcast_to(p[0], (k, p[0].shape[1])).ravel() for p in pairs.values()])
    b = np.concatenate([np.broadcast_to(p[1], (k, p[1].shape[1])).ravel() for p in pairs.values()])
    only_a, only_b = int((a & ~b).sum()), int((~a & b).sum())
    table = [[int(a.sum()), int((~a).sum())], [int(b.sum()), int((~b).sum())]]
    # Per-seed macro rates (mean over skills of each seed's rate), then their mean.
    seeds_a = np.mean([p[0].mean(axis=1) for p in pairs.values()], axis=0) * 100.0
    seeds_b = np.mean([p[1].mean(axis=1) for p in pairs.values()], axis=0) * 100.0
    rate_a, rate_b = float(seeds_a.mean()), float(seeds_b.mean())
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
        k_a,
        k_b,
        _welch(seeds_a, seeds_b),
        _test_name(k_a, k_b),
    )


def _test_name(k_a: int, k_b: int) -> str:
    if k_a == k_b == 1:
        return "exact McNemar, paired on episode seeds"
    tests = f"exact McNemar on pooled (training-seed pair, episode) pairs ({k_a} vs {k_b} seeds)"
    if k_a > 1 and k_b > 1:
        tests += "; Welch t-test on per-seed rates"
    return tests


def _seed_pairs(a: Arm, b: Arm) -> tuple[list[int | None], list[int | None]]:
    """Which training seed of A meets which of B (equal counts, or one side a single run)."""
    sa, sb = a.train_seeds, b.train_seeds
    if len(sa) == len(sb) or len(sa) == 1 or len(sb) == 1:
        return sa, sb
    raise ValueError(
        f"A has {len(sa)} training seeds {sa} and B {len(sb)} {sb}: seed sets are paired seed by "
        "seed, so they need as many seeds (or one side a single evaluation)"
    )


def compare(
    a: Outcomes | Arm,
    b: Outcomes | Arm,
    *,
    reps: int = 10_000,
    seed: int = 0,
    shared_only: bool = False,
) -> tuple[list[Comparison], list[str]]:
    """Per-skill comparisons, then the macro row ``"MEAN"``; ``a`` / ``b`` are one evaluation's
    outcomes or :class:`Arm` s (seed sets, see the module docstring).

    Returns the rows and notes (skills only one side evaluated; with ``shared_only``, seeds not
    shared and left out).

    Raises:
        ValueError: the arms lie on different splits; their episode seeds differ (unless
            ``shared_only``); the seeds of one arm's training runs differ; no (skill, seed) is
            shared; seed counts that cannot be paired.
    """
    arm_a, arm_b = Arm.of(a, "A"), Arm.of(b, "B")
    if arm_a.split != arm_b.split:
        raise ValueError(
            f"A ({arm_a.source}) was evaluated on the {arm_a.split} split and B ({arm_b.source}) "
            f"on the {arm_b.split} split: compare evaluations of the same split"
        )
    seeds_a, seeds_b = _seed_pairs(arm_a, arm_b)
    rng = np.random.default_rng(seed)
    notes: list[str] = []
    pairs: dict[str, Pair] = {}
    first_a, first_b = arm_a.runs[seeds_a[0]], arm_b.runs[seeds_b[0]]
    for skill in list(first_a) + [s for s in first_b if s not in first_a]:
        if skill not in first_a or skill not in first_b:
            notes.append(f"{skill}: evaluated by {'A' if skill in first_a else 'B'} only")
            continue
        per_run = [(_run_name("A", k), arm_a.runs[k].get(skill, {})) for k in seeds_a] + [
            (_run_name("B", k), arm_b.runs[k].get(skill, {})) for k in seeds_b
        ]
        shared = sorted(set.intersection(*(set(o) for _, o in per_run)))
        union = set.union(*(set(o) for _, o in per_run))
        if len(union) != len(shared):
            if not shared_only:
                raise ValueError(_seed_mismatch(skill, per_run, shared))
            notes.append(f"{skill}: {len(union) - len(shared)} seed(s) not shared, left out")
        if not shared:
            continue
        pairs[skill] = (
            np.array([[arm_a.runs[k][skill][s] for s in shared] for k in seeds_a], dtype=bool),
            np.array([[arm_b.runs[k][skill][s] for s in shared] for k in seeds_b], dtype=bool),
        )
    if not pairs:
        raise ValueError("the two evaluations share no (skill, seed): nothing to compare")
    rows = [_row(skill, {skill: p}, reps, rng) for skill, p in pairs.items()]
    if len(pairs) > 1:
        rows.append(_row("MEAN", pairs, reps, rng))
    return rows, notes


def _run_name(side: str, train_seed: int | None) -> str:
    return side if train_seed is None else f"{side} (training seed {train_seed})"


def _seed_mismatch(skill: str, per_run: list[tuple[str, dict[int, bool]]], shared: list) -> str:
    sizes = ", ".join(f"{name}: {len(o)}" for name, o in per_run)
    return (
        f"{skill}: the evaluations ran different episode seeds ({sizes} episodes, {len(shared)} "
        "shared); compare evaluations of the same protocol, or pass shared_only "
        "(scripts/compare.py --shared-only) to pair on the shared seeds alone"
    )


def compare_files(
    a: str | Path | Sequence[str | Path],
    b: str | Path | Sequence[str | Path],
    *,
    reps: int = 10_000,
    seed: int = 0,
    shared_only: bool = False,
) -> tuple[list[Comparison], list[str]]:
    """:func:`compare` on two ``episodes.jsonl`` files (or folders holding them). An arm may be
    a list of files of disjoint skills (one policy per skill group), merged by
    :func:`merge_arms`."""
    return compare(_load_arm(a), _load_arm(b), reps=reps, seed=seed, shared_only=shared_only)


def _load_arm(paths: str | Path | Sequence[str | Path]) -> Arm:
    if isinstance(paths, str | Path):
        return load_arm(paths)
    return merge_arms([load_arm(p) for p in paths])


def comparison_table(rows: Sequence[Comparison], name_a: str = "A", name_b: str = "B") -> str:
    """Markdown: per skill both rates, the difference with its 95% bootstrap interval, the
    discordant pairs and the p-values (with seed sets also Welch's over seeds), then a line
    naming the tests."""
    seeds = any(r.p_seeds is not None for r in rows)
    lines = [
        f"| skill | n | {name_a} % | {name_b} % | diff (95% CI) | {name_a} only / {name_b} only "
        "| McNemar p | Fisher p |" + (" seeds (Welch) p |" if seeds else ""),
        "|---|---|---|---|---|---|---|---|" + ("---|" if seeds else ""),
    ]
    for r in rows:
        short = r.name.split("-v")[0].split("-", 1)[-1]
        welch = "" if not seeds else " n/a |" if r.p_seeds is None else f" {r.p_seeds:.3g} |"
        lines.append(
            f"| {short} | {r.n} | {r.rate_a:.1f} | {r.rate_b:.1f} | {r.diff:+.1f} "
            f"({r.ci_low:+.1f}, {r.ci_high:+.1f}) | {r.only_a} / {r.only_b} | {r.p_mcnemar:.3g} "
            f"| {r.p_fisher:.3g} |" + welch
        )
    lines.append("")
    lines.append(f"Tests: {rows[-1].test}; Fisher's exact test on the pooled 2x2 counts.")
    return "\n".join(lines)
