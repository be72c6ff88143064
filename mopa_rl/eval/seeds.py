"""Evaluating a seed set: every training seed of one recipe on the same episodes, one report.

A reported row is a recipe, not a run: ``scripts/train.py 'seeds=[0,1,2]'`` trains it with
several training seeds (:mod:`mopa_rl.train.seeds`) and :func:`evaluate_seed_set` evaluates each
seed's policy with the same protocol and episode seeds, into ``OUT/seed_<k>/`` (a complete
evaluation folder each), then writes ``OUT/results.*`` whose primary row is the aggregate
(:func:`aggregate_seeds`): per skill the mean over seeds of the seed's success rate, the sample
standard deviation over seeds (``ddof=1``: the seeds are a sample of training runs) and the 95%
Wilson interval over every episode of every seed; the suite's macro-average likewise, its std
over the seeds' macro-averages. The per-seed rows follow, and ``OUT/episodes.jsonl`` holds every
episode with its ``train_seed``, so ``scripts/compare.py`` can pair two seed sets per seed and
episode.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

from mopa_rl.checkpoints import seed_run_dir

from .intervals import macro_interval, spread, wilson_interval
from .report import EpisodeResult, SkillScore, SuiteReport, read_episodes, write_report

__all__ = ["aggregate_seeds", "evaluate_seed_set", "seed_set_entry", "seed_set_label"]


def seed_set_label(name: str, seeds: list[int]) -> str:
    """The aggregate row's label: ``"NAME, mean ± sd over 3 seeds"``."""
    return f"{name}, mean ± sd over {len(seeds)} training seeds"


def aggregate_seeds(name: str, reports: Mapping[int, SuiteReport]) -> SuiteReport:
    """The row of a seed set: ``reports`` maps each training seed to its evaluation.

    Per skill: ``mean`` over seeds of each seed's rate, ``std`` the sample std over seeds (None
    with one seed), ``runs`` the per-seed rates in seed order, ``ci95`` the Wilson interval over
    all episodes of all seeds. The suite: the macro-average, its ``std`` over the seeds'
    macro-averages and the interval over every episode.

    Raises:
        ValueError: no reports, or seeds that evaluated different skills.
    """
    if not reports:
        raise ValueError("aggregate_seeds: no per-seed reports")
    order = sorted(reports)
    skills = [s.skill for s in reports[order[0]].skills]
    for seed in order:
        have = [s.skill for s in reports[seed].skills]
        if have != skills:
            raise ValueError(f"seed {seed} evaluated {have}, seed {order[0]} evaluated {skills}")
    scores = []
    for i, skill in enumerate(skills):
        per = [reports[seed].skills[i] for seed in order]
        rates = [s.mean for s in per]
        k, n = sum(s.successes for s in per), sum(s.episodes for s in per)
        scores.append(
            SkillScore(
                skill,
                sum(rates) / len(rates),
                spread(rates, ddof=1),
                tuple(rates),
                n,
                sum(s.mean_return * s.episodes for s in per) / n,
                {},
                k,
                wilson_interval(k, n),
            )
        )
    macros = [reports[seed].mean for seed in order]
    return SuiteReport(
        name,
        tuple(scores),
        sum(s.mean for s in scores) / len(scores),
        macro_interval([(s.successes, s.episodes) for s in scores]),
        spread(macros, ddof=1),
    )


def evaluate_seed_set(
    policies: Mapping[int, Any],
    evaluate: Callable[[Any, Path, str], tuple[SuiteReport, dict[str, Path]]],
    *,
    out_dir: str | Path,
    name: str,
    extra: Mapping[str, Any] | None = None,
) -> tuple[SuiteReport, dict[int, SuiteReport], list[EpisodeResult]]:
    """Evaluate every seed's policy and write the seed set's report into ``out_dir``.

    Args:
        policies: ``{training seed: policy}`` (a :class:`~.runner.PolicySpec` or a routed
            mapping, whatever ``evaluate`` takes).
        evaluate: ``evaluate(policy, out_dir, row_name) -> (report, paths)``, e.g.
            :func:`~.protocol.evaluate_suite` with the protocol bound; it must use the same
            episode plan for every seed.
        out_dir: ``OUT``; seed ``k`` is evaluated into ``OUT/seed_<k>``.
        name: the recipe's label (the aggregate row is :func:`seed_set_label` of it).
        extra: more top-level entries of ``results.json`` (the protocol).

    Returns:
        The aggregate row, the per-seed reports and every episode (``train_seed`` set).
    """
    out = Path(out_dir)
    reports: dict[int, SuiteReport] = {}
    episodes: list[EpisodeResult] = []
    for seed in sorted(policies):
        sub = seed_run_dir(out, seed)
        report, paths = evaluate(policies[seed], sub, f"{name} (seed {seed})")
        reports[seed] = report
        mine = [_with_seed(e, seed) for e in read_episodes(paths["episodes"])]
        episodes += mine
    _check_same_episodes(episodes)
    aggregate = aggregate_seeds(seed_set_label(name, sorted(policies)), reports)
    body = {**dict(extra or {}), "seed_set": seed_set_entry(reports)}
    write_report(out, [aggregate, *reports.values()], episodes, body)
    return aggregate, reports, episodes


def seed_set_entry(reports: Mapping[int, SuiteReport]) -> dict[str, Any]:
    """What ``results.json`` records under ``"seed_set"``: the seeds, each one's macro-average,
    and how the spread was computed."""
    return {
        "seeds": sorted(reports),
        "per_seed_mean": {str(k): reports[k].mean for k in sorted(reports)},
        "folders": {str(k): seed_run_dir(".", k).name for k in sorted(reports)},
        "std": "sample standard deviation over training seeds (ddof=1)",
    }


def _with_seed(e: EpisodeResult, seed: int) -> EpisodeResult:
    from dataclasses import replace

    return replace(e, train_seed=seed)


def _check_same_episodes(episodes: list[EpisodeResult]) -> None:
    """Every seed must have run the same (skill, run, seed) episodes, or the rows do not pair."""
    plans: dict[int | None, set[tuple[str, int, int]]] = {}
    for e in episodes:
        plans.setdefault(e.train_seed, set()).add((e.skill, e.run, e.seed))
    first = next(iter(plans.values()))
    for seed, plan in plans.items():
        if plan != first:
            raise ValueError(f"training seed {seed} was evaluated on other episodes than the rest")
