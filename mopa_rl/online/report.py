"""DAgger results: a markdown table of success per iteration and the success-vs-iteration curve."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["plot_curve", "summary_table"]


def _mean_return(row: dict[str, Any]) -> str:
    """The macro-average of the skills' mean episode returns ("-" for results written before
    evaluation recorded returns)."""
    rets = [s.get("mean_return") for s in row["skills"].values()]
    if not rets or any(r is None for r in rets):
        return "-"
    return f"{sum(rets) / len(rets):.1f}"


def summary_table(summary: dict[str, Any]) -> str:
    """Markdown: one row per iteration (0 = the imitation start), per-skill success and mean (%),
    then the mean episode return (it moves before success does on a small budget)."""
    rows = summary["iterations"]
    skills = list(rows[0]["skills"]) if rows else []
    head = "| iteration | " + " | ".join(
        s.removeprefix("MiniHAB-").removesuffix("-v0") for s in skills
    )
    lines = [head + " | mean | mean return |", "|---" * (len(skills) + 3) + "|"]
    for r in rows:
        cells = [f"{r['skills'][s]['mean']:.1f}" for s in skills]
        lines.append(
            f"| {r['iteration']} | "
            + " | ".join(cells)
            + f" | {r['mean']:.1f} | {_mean_return(r)} |"
        )
    return "\n".join(lines)


def plot_curve(summary: dict[str, Any], path: str | Path) -> Path:
    """Success (%) per iteration, one line per skill and the suite mean; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = summary["iterations"]
    its = [r["iteration"] for r in rows]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    for skill in rows[0]["skills"] if rows else []:
        ax.plot(its, [r["skills"][skill]["mean"] for r in rows], marker="o", alpha=0.6, label=skill)
    ax.plot(its, [r["mean"] for r in rows], marker="s", color="black", lw=2, label="mean")
    ax.set_xlabel("DAgger iteration (0 = imitation)")
    ax.set_ylabel("success (%)")
    ax.set_ylim(-2, 102)
    ax.legend(fontsize=7)
    fig.tight_layout()
    path = Path(path)
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=120)
    plt.close(fig)
    tmp.replace(path)
    return path
