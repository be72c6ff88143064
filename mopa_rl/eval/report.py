"""Aggregating episode outcomes into the paper's table, and writing it (JSON, CSV, markdown, PNG).

Protocol (paper, Experiments): for each skill, ``R`` runs of ``E`` held-out episodes; a skill's score
is the mean success rate over runs and its spread the standard deviation over runs (population
std, ``ddof=0``, as numpy computes by default); the suite score is the macro-average of the skill
means. Success rates are reported in percent.
"""

from __future__ import annotations

import csv
import json
import math
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

__all__ = [
    "EpisodeResult",
    "SkillScore",
    "SuiteReport",
    "markdown_table",
    "plot_success",
    "summarize",
    "write_report",
]


@dataclass(frozen=True)
class EpisodeResult:
    """One evaluated episode."""

    skill: str
    run: int
    seed: int
    success: bool
    steps: int
    ret: float = 0.0
    video: str | None = None


@dataclass(frozen=True)
class SkillScore:
    """A skill's success over runs, in percent, and its mean episode return over all episodes
    (MS-HAB's dense reward: it separates policies on a CPU budget where success is still 0)."""

    skill: str
    mean: float
    std: float
    runs: tuple[float, ...]
    episodes: int
    mean_return: float = 0.0


@dataclass(frozen=True)
class SuiteReport:
    """Per-skill scores and the suite's macro-average (percent)."""

    name: str
    skills: tuple[SkillScore, ...]
    mean: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "mean": self.mean,
            "skills": {
                s.skill: {
                    "mean": s.mean,
                    "std": s.std,
                    "runs": list(s.runs),
                    "episodes": s.episodes,
                    "mean_return": s.mean_return,
                }
                for s in self.skills
            },
        }


def _mean_std(values: Sequence[float]) -> tuple[float, float]:
    m = sum(values) / len(values)
    return m, math.sqrt(sum((v - m) ** 2 for v in values) / len(values))


def summarize(
    name: str, results: Iterable[EpisodeResult], skills: Sequence[str] | None = None
) -> SuiteReport:
    """Per-skill mean/std of success over runs and the suite macro-average.

    Args:
        name: row label (a checkpoint name, ``"expert"``, ...).
        results: every evaluated episode.
        skills: column order (default: order of first appearance); a listed skill without
            results is an error, so a silently missing skill cannot inflate the mean.
    """
    by_skill: dict[str, dict[int, list[bool]]] = defaultdict(lambda: defaultdict(list))
    returns: dict[str, list[float]] = defaultdict(list)
    order: list[str] = []
    for r in results:
        if r.skill not in by_skill:
            order.append(r.skill)
        by_skill[r.skill][r.run].append(bool(r.success))
        returns[r.skill].append(float(r.ret))
    skills = list(skills) if skills is not None else order
    missing = [s for s in skills if s not in by_skill]
    if missing:
        raise ValueError(f"no evaluated episodes for skill(s) {missing}")
    scores = []
    for skill in skills:
        runs = by_skill[skill]
        rates = [100.0 * sum(v) / len(v) for _, v in sorted(runs.items())]
        mean, std = _mean_std(rates)
        rets = returns[skill]
        scores.append(
            SkillScore(
                skill,
                mean,
                std,
                tuple(rates),
                sum(len(v) for v in runs.values()),
                sum(rets) / len(rets),
            )
        )
    return SuiteReport(name, tuple(scores), sum(s.mean for s in scores) / len(scores))


def _short(skill: str) -> str:
    """``MiniHAB-PickApple-v0`` -> ``PickApple``: the paper's column headers."""
    core = skill.split("-v")[0]
    return core.split("-", 1)[1] if "-" in core else core


def markdown_table(reports: Sequence[SuiteReport]) -> str:
    """The paper's layout: one row per method, one column per skill (mean +- std), then the mean."""
    skills = [s.skill for s in reports[0].skills]
    head = ["Method", *[_short(s) for s in skills], "Mean"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rep in reports:
        by = {s.skill: s for s in rep.skills}
        cells = [
            rep.name,
            *[f"{by[s].mean:.1f} ± {by[s].std:.1f}" for s in skills],
            f"{rep.mean:.1f}",
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _write_atomic(path: Path, text: str) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text)
    tmp.replace(path)


def write_report(
    out_dir: str | Path,
    reports: Sequence[SuiteReport],
    episodes: Sequence[EpisodeResult],
    extra: Mapping[str, Any] | None = None,
) -> dict[str, Path]:
    """Write ``results.json`` (the first report is the primary one: ``skills``/``mean`` at the top
    level), ``results.csv``, ``results.md``, ``episodes.jsonl`` and ``success.png``."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    primary = reports[0].to_dict()
    payload = {**primary, "rows": [r.to_dict() for r in reports], **dict(extra or {})}
    paths = {"json": out / "results.json", "csv": out / "results.csv", "md": out / "results.md"}
    _write_atomic(paths["json"], json.dumps(payload, indent=1))
    rows = [
        {
            "method": r.name,
            "skill": s.skill,
            "mean": s.mean,
            "std": s.std,
            "runs": " ".join(f"{v:.1f}" for v in s.runs),
            "episodes": s.episodes,
            "mean_return": s.mean_return,
        }
        for r in reports
        for s in r.skills
    ] + [
        {
            "method": r.name,
            "skill": "MEAN",
            "mean": r.mean,
            "std": "",
            "runs": "",
            "episodes": "",
            "mean_return": "",
        }
        for r in reports
    ]
    tmp = paths["csv"].with_name("results.csv.tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)
    tmp.replace(paths["csv"])
    _write_atomic(paths["md"], markdown_table(reports) + "\n")
    paths["episodes"] = out / "episodes.jsonl"
    _write_atomic(paths["episodes"], "".join(json.dumps(asdict(e)) + "\n" for e in episodes))
    paths["png"] = plot_success(reports, out / "success.png")
    return paths


def plot_success(reports: Sequence[SuiteReport], path: Path) -> Path:
    """Grouped bar chart of per-skill success (mean +- std over runs), one colour per row."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    skills = [s.skill for s in reports[0].skills] + ["Mean"]
    width = 0.8 / len(reports)
    fig, ax = plt.subplots(figsize=(1.2 * len(skills) + 2, 3.6))
    for i, rep in enumerate(reports):
        by = {s.skill: s for s in rep.skills}
        means = [by[s].mean for s in skills[:-1]] + [rep.mean]
        stds = [by[s].std for s in skills[:-1]] + [0.0]
        xs = [j + (i - (len(reports) - 1) / 2) * width for j in range(len(skills))]
        ax.bar(xs, means, width, yerr=stds, capsize=2, label=rep.name)
    ax.set_xticks(range(len(skills)))
    ax.set_xticklabels([_short(s) for s in skills], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("success (%)")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
