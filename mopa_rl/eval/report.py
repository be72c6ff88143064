"""Aggregating episode outcomes into the paper's table, and writing it (JSON, CSV, markdown, PNG).

Protocol (paper, Experiments): for each skill, ``R`` runs of ``E`` held-out episodes; a skill's score
is the mean success rate over runs and its spread the standard deviation over runs (population
std, ``ddof=0``, as numpy computes by default; None with a single run, where it is undefined);
the suite score is the macro-average of the skill means. Every rate also carries its 95% Wilson
interval over all its episodes (:mod:`.intervals`). Success rates are reported in percent.
"""

from __future__ import annotations

import csv
import json
from collections import defaultdict
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .breakdown import skill_breakdown
from .intervals import macro_interval, spread, wilson_interval

__all__ = [
    "TABLE_LEGEND",
    "EpisodeResult",
    "SkillScore",
    "SuiteReport",
    "breakdown_table",
    "markdown_table",
    "plot_breakdown",
    "plot_success",
    "rate_cell",
    "read_episodes",
    "summarize",
    "write_report",
]


@dataclass(frozen=True)
class EpisodeResult:
    """One evaluated episode; ``checks`` / ``values``: its :class:`~.breakdown.CheckTracker`."""

    skill: str
    run: int
    seed: int
    success: bool
    steps: int
    ret: float = 0.0
    video: str | None = None
    checks: dict[str, dict[str, Any]] = field(default_factory=dict)
    values: dict[str, dict[str, float]] = field(default_factory=dict)
    #: the training seed of the policy that acted (an evaluation of a seed set), else None
    train_seed: int | None = None


@dataclass(frozen=True)
class SkillScore:
    """A skill's success over runs, in percent, and its mean episode return over all episodes
    (MS-HAB's dense reward: it separates policies on a CPU budget where success is still 0).
    ``std``: over runs, None with one run; ``ci95``: the Wilson interval over all ``episodes``."""

    skill: str
    mean: float
    std: float | None
    runs: tuple[float, ...]
    episodes: int
    mean_return: float = 0.0
    #: :func:`~.breakdown.skill_breakdown` of the skill's episodes (rates of each check).
    breakdown: dict[str, Any] = field(default_factory=dict)
    successes: int = 0
    ci95: tuple[float, float] = (0.0, 100.0)

    def to_dict(self) -> dict[str, Any]:
        return {
            "mean": self.mean,
            "std": self.std,
            "runs": list(self.runs),
            "episodes": self.episodes,
            "successes": self.successes,
            "ci95": list(self.ci95),
            "mean_return": self.mean_return,
            "breakdown": self.breakdown,
        }

    @classmethod
    def from_dict(cls, skill: str, d: Mapping[str, Any]) -> SkillScore:
        """The inverse of :meth:`to_dict`; reports written before the intervals existed get
        theirs from their runs (equal episodes per run)."""
        runs = tuple(float(v) for v in d["runs"])
        n = int(d["episodes"])
        k = d.get("successes")
        if k is None:  # an older report: the count from the per-run rates
            k = round(sum(runs) / 100.0 * n / max(len(runs), 1))
        ci = d.get("ci95") or wilson_interval(int(k), n)
        std = d.get("std")
        return cls(
            skill,
            float(d["mean"]),
            None if std is None or len(runs) < 2 else float(std),
            runs,
            n,
            float(d.get("mean_return", 0.0)),
            dict(d.get("breakdown", {})),
            int(k),
            (float(ci[0]), float(ci[1])),
        )


@dataclass(frozen=True)
class SuiteReport:
    """Per-skill scores and the suite's macro-average (percent) with its 95% interval
    (:func:`~.intervals.macro_interval`); ``std``: the macro's spread over training seeds (a
    seed set's aggregate row, :mod:`.seeds`), else None."""

    name: str
    skills: tuple[SkillScore, ...]
    mean: float
    ci95: tuple[float, float] = (0.0, 100.0)
    std: float | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "name": self.name,
            "mean": self.mean,
            "std": self.std,
            "ci95": list(self.ci95),
            "skills": {s.skill: s.to_dict() for s in self.skills},
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> SuiteReport:
        """A report from its :meth:`to_dict` (a ``results.json`` or one of its ``rows``)."""
        skills = tuple(SkillScore.from_dict(k, v) for k, v in d["skills"].items())
        ci = d.get("ci95") or macro_interval([(s.successes, s.episodes) for s in skills])
        std = d.get("std")
        return cls(
            str(d["name"]),
            skills,
            float(d["mean"]),
            (float(ci[0]), float(ci[1])),
            None if std is None else float(std),
        )


def _mean_std(values: Sequence[float]) -> tuple[float, float | None]:
    return sum(values) / len(values), spread(values, ddof=0)


def summarize(
    name: str, results: Iterable[EpisodeResult], skills: Sequence[str] | None = None
) -> SuiteReport:
    """Per-skill mean/std of success over runs and the suite macro-average.

    Args:
        name: row label (a checkpoint name, ``"demonstrator"``, ...).
        results: every evaluated episode.
        skills: column order (default: order of first appearance); a listed skill without
            results is an error, so a silently missing skill cannot inflate the mean.
    """
    by_skill: dict[str, dict[int, list[bool]]] = defaultdict(lambda: defaultdict(list))
    returns: dict[str, list[float]] = defaultdict(list)
    tracked: dict[str, list[tuple[dict, dict]]] = defaultdict(list)
    order: list[str] = []
    for r in results:
        if r.skill not in by_skill:
            order.append(r.skill)
        by_skill[r.skill][r.run].append(bool(r.success))
        returns[r.skill].append(float(r.ret))
        tracked[r.skill].append((r.checks, r.values))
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
        n = sum(len(v) for v in runs.values())
        k = sum(sum(v) for v in runs.values())
        scores.append(
            SkillScore(
                skill,
                mean,
                std,
                tuple(rates),
                n,
                sum(rets) / len(rets),
                skill_breakdown(tracked[skill]),
                k,
                wilson_interval(k, n),
            )
        )
    macro = sum(s.mean for s in scores) / len(scores)
    return SuiteReport(
        name, tuple(scores), macro, macro_interval([(s.successes, s.episodes) for s in scores])
    )


def rate_cell(mean: float, std: float | None, ci95: tuple[float, float]) -> str:
    """``"60.0 ± 4.1 [46, 72]"``: the mean, the spread where there is one, the 95% interval."""
    spread_part = "" if std is None else f" ± {std:.1f}"
    return f"{mean:.1f}{spread_part} [{ci95[0]:.0f}, {ci95[1]:.0f}]"


#: The legend under every success table.
TABLE_LEGEND = (
    "Success % over all episodes of a skill; ± the std over evaluation runs (only with several "
    "runs); [the 95% Wilson interval over the episodes]."
)


def _short(skill: str) -> str:
    """``MiniHAB-PickApple-v0`` -> ``PickApple``: the paper's column headers."""
    core = skill.split("-v")[0]
    return core.split("-", 1)[1] if "-" in core else core


def markdown_table(reports: Sequence[SuiteReport]) -> str:
    """The paper's layout: one row per method, one column per skill, then the macro mean; each
    cell :func:`rate_cell` (mean, ± std over runs where there are several, [95% interval])."""
    skills = [s.skill for s in reports[0].skills]
    head = ["Method", *[_short(s) for s in skills], "Mean"]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for rep in reports:
        by = {s.skill: s for s in rep.skills}
        cells = [
            rep.name,
            *[rate_cell(by[s].mean, by[s].std, by[s].ci95) for s in skills],
            rate_cell(rep.mean, rep.std, rep.ci95),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


#: Float entries worth a column in the breakdown (the articulation's progress).
_BREAKDOWN_VALUES = ("articulation_fraction",)


def breakdown_table(reports: Sequence[SuiteReport]) -> str:
    """Where each row fails: per skill, each check as ``ever / end`` (% of episodes true at some
    step / at the episode's end), and the joint fraction reached (mean max / mean end)."""
    lines = [
        "| Method | Skill | checks: % ever / % at the end (mean first step) |",
        "|---|---|---|",
    ]
    for rep in reports:
        for s in rep.skills:
            parts = []
            for name, r in s.breakdown.items():
                if name == "values":
                    continue
                first = "" if r["first_step"] is None else f" (t={r['first_step']:.0f})"
                parts.append(f"{name} {r['ever']:.0f} / {r['end']:.0f}{first}")
            for name, v in s.breakdown.get("values", {}).items():
                if name in _BREAKDOWN_VALUES:
                    parts.append(f"{name} max {v['max']:.2f} / end {v['end']:.2f}")
            lines.append(f"| {rep.name} | {_short(s.skill)} | {' · '.join(parts) or '-'} |")
    return "\n".join(lines)


def plot_breakdown(reports: Sequence[SuiteReport], path: Path) -> Path:
    """One panel per skill: each check's share of episodes true at some step (light) and at the
    end (dark), one bar pair per row (policy, demonstrator)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    skills = [s.skill for s in reports[0].skills]
    fig, axes = plt.subplots(
        1, len(skills), figsize=(2.6 * len(skills) + 1, 3.2), squeeze=False, sharey=True
    )
    for ax, skill in zip(axes[0], skills, strict=True):
        names: list[str] = []
        for rep in reports:
            for s in rep.skills:
                if s.skill == skill:
                    names += [k for k in s.breakdown if k != "values" and k not in names]
        width = 0.8 / len(reports)
        for i, rep in enumerate(reports):
            b = next(s.breakdown for s in rep.skills if s.skill == skill)
            xs = [j + (i - (len(reports) - 1) / 2) * width for j in range(len(names))]
            ever = [b.get(n, {}).get("ever", 0.0) for n in names]
            end = [b.get(n, {}).get("end", 0.0) for n in names]
            bars = ax.bar(xs, ever, width, alpha=0.35, label=f"{rep.name}: ever")
            ax.bar(
                xs, end, width, color=bars.patches[0].get_facecolor()[:3], label=f"{rep.name}: end"
            )
        ax.set_title(_short(skill), fontsize=9)
        ax.set_xticks(range(len(names)))
        ax.set_xticklabels(names, rotation=60, ha="right", fontsize=6)
        ax.set_ylim(0, 105)
    axes[0][0].set_ylabel("% of episodes")
    axes[0][-1].legend(fontsize=6, loc="upper right")
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path


def read_episodes(path: str | Path) -> list[EpisodeResult]:
    """The episodes of an ``episodes.jsonl`` (what :func:`write_report` wrote).

    Raises:
        FileNotFoundError / ValueError: naming the file (and line) that is missing or malformed.
    """
    p = Path(path)
    if not p.is_file():
        raise FileNotFoundError(f"{p}: no such episodes file (scripts/evaluate.py writes it)")
    out = []
    for n, line in enumerate(p.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            out.append(EpisodeResult(**json.loads(line)))
        except (json.JSONDecodeError, TypeError) as err:
            raise ValueError(f"{p}:{n}: not an episode record ({err})") from err
    return out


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
            "std": "" if s.std is None else s.std,
            "ci_low": s.ci95[0],
            "ci_high": s.ci95[1],
            "runs": " ".join(f"{v:.1f}" for v in s.runs),
            "episodes": s.episodes,
            "successes": s.successes,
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
            "ci_low": r.ci95[0],
            "ci_high": r.ci95[1],
            "runs": "",
            "episodes": sum(s.episodes for s in r.skills),
            "successes": sum(s.successes for s in r.skills),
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
    md = (
        markdown_table(reports)
        + f"\n\n{TABLE_LEGEND}\n\n## Where episodes fail\n\n"
        + breakdown_table(reports)
    )
    _write_atomic(paths["md"], md + "\n")
    paths["episodes"] = out / "episodes.jsonl"
    _write_atomic(paths["episodes"], "".join(json.dumps(asdict(e)) + "\n" for e in episodes))
    paths["png"] = plot_success(reports, out / "success.png")
    if any(s.breakdown for r in reports for s in r.skills):
        paths["breakdown_png"] = plot_breakdown(reports, out / "breakdown.png")
    return paths


def plot_success(reports: Sequence[SuiteReport], path: Path) -> Path:
    """Grouped bar chart of per-skill success, one colour per row; the error bars are the 95%
    Wilson intervals over each rate's episodes (asymmetric), not a spread over runs."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    skills = [s.skill for s in reports[0].skills] + ["Mean"]
    width = 0.8 / len(reports)
    fig, ax = plt.subplots(figsize=(1.2 * len(skills) + 2, 3.6))
    for i, rep in enumerate(reports):
        by = {s.skill: s for s in rep.skills}
        means = [by[s].mean for s in skills[:-1]] + [rep.mean]
        cis = [by[s].ci95 for s in skills[:-1]] + [rep.ci95]
        err = [[max(m - lo, 0.0) for m, (lo, _) in zip(means, cis, strict=True)],
               [max(hi - m, 0.0) for m, (_, hi) in zip(means, cis, strict=True)]]  # fmt: skip
        xs = [j + (i - (len(reports) - 1) / 2) * width for j in range(len(skills))]
        ax.bar(xs, means, width, yerr=err, capsize=2, label=rep.name)
    ax.set_xticks(range(len(skills)))
    ax.set_xticklabels([_short(s) for s in skills], rotation=20, ha="right", fontsize=8)
    ax.set_ylabel("success (%), 95% interval")
    ax.set_ylim(0, 105)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
