"""The ablation table in the paper's form (variant, average success, delta to the full model), with
the mean return and its delta beside it (on a small CPU budget success can be 0 for every variant
while the return still separates them): markdown, CSV, JSON and a bar chart."""

from __future__ import annotations

import csv
import io
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from mopa_rl.models.variants import ablation_label

from .ablation import VariantOutcome, variant_metrics
from .io import write_json, write_text

__all__ = ["ablation_rows", "markdown_table", "write_ablation_report"]

_COLUMNS = (
    "variant",
    "label",
    "status",
    "success",
    "delta_success",
    "mean_return",
    "delta_return",
    "train_s",
    "eval_s",
    "steps",
    "batch_size",
    "episodes",
)


def ablation_rows(
    outcomes: Sequence[VariantOutcome], reference: str = "mopa"
) -> list[dict[str, Any]]:
    """One row per variant, the reference last (as in the paper); deltas are variant - reference.

    Failed variants keep a row with ``success`` / ``mean_return`` ``None`` and their error.
    """
    rows = []
    for o in outcomes:
        row: dict[str, Any] = {
            "variant": o.variant,
            "label": ablation_label(o.variant),
            "status": "done" if o.status in ("done", "skipped") else o.status,
            "success": None,
            "mean_return": None,
            "train_s": o.times.get("train_s"),
            "eval_s": o.times.get("eval_s"),
            "dir": str(o.dir),
        }
        if row["status"] == "done":
            m = variant_metrics(o.dir)
            row.update(success=m["success"], mean_return=m["mean_return"], skills=m["skills"])
            row.update(
                episodes=m["episodes"], **{k: m["train"][k] for k in ("steps", "batch_size")}
            )
        else:
            row["error"] = o.error
        rows.append(row)
    ref = next((r for r in rows if r["variant"] == reference and r["success"] is not None), None)
    for r in rows:
        for key, delta in (("success", "delta_success"), ("mean_return", "delta_return")):
            ok = ref is not None and r[key] is not None and r is not ref
            r[delta] = r[key] - ref[key] if ok else None
    return [r for r in rows if r["variant"] != reference] + [
        r for r in rows if r["variant"] == reference
    ]


def _delta(value: float | None, is_reference: bool, digits: int = 1) -> str:
    if is_reference:
        return "--"
    if value is None:
        return "n/a"
    arrow = "↓" if value < 0 else "↑" if value > 0 else "±"
    return f"{arrow} {abs(value):.{digits}f}"


def markdown_table(rows: Sequence[Mapping[str, Any]], reference: str = "mopa") -> str:
    """``| Variant | Avg. SR | ΔSR | Mean return | ΔReturn |``, success in percent."""
    lines = [
        "| Variant | Avg. SR | ΔSR | Mean return | ΔReturn |",
        "|---|---|---|---|---|",
    ]
    for r in rows:
        is_ref = r["variant"] == reference
        if r["success"] is None:
            cells = [r["label"], "failed", "", "", ""]
        else:
            cells = [
                f"**{r['label']}**" if is_ref else r["label"],
                f"{r['success']:.1f}",
                _delta(r["delta_success"], is_ref),
                f"{r['mean_return']:.2f}",
                _delta(r["delta_return"], is_ref, digits=2),
            ]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _csv(rows: Sequence[Mapping[str, Any]]) -> str:
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(_COLUMNS), extrasaction="ignore")
    writer.writeheader()
    for r in rows:
        writer.writerow({k: "" if r.get(k) is None else r.get(k) for k in _COLUMNS})
    return buf.getvalue()


def write_ablation_report(
    out: str | Path,
    outcomes: Sequence[VariantOutcome],
    settings: Mapping[str, Any],
    reference: str = "mopa",
) -> tuple[dict[str, Path], str]:
    """Write ``results.md``, ``results.csv``, ``results.json`` and ``ablation.png`` into ``out``.

    Returns:
        ``({"md", "csv", "json", "png"} -> path, the markdown table)``.
    """
    out = Path(out)
    rows = ablation_rows(outcomes, reference)
    table = markdown_table(rows, reference)
    note = (
        f"Average success rate (%) and mean episode return, macro-averaged over the skills of "
        f"{settings['suite']}; deltas are each variant minus {ablation_label(reference)}."
    )
    paths = {
        "md": write_text(out / "results.md", table + "\n\n" + note + "\n"),
        "csv": write_text(out / "results.csv", _csv(rows)),
        "json": write_json(
            out / "results.json",
            {"reference": reference, "settings": dict(settings), "rows": rows, "table": table},
        ),
    }
    from .plots import plot_ablation  # matplotlib and torch: only once there is a table to draw

    paths["png"] = plot_ablation(rows, out / "ablation.png", reference)
    return paths, table
