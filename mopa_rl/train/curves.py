"""The training-loss curve of a run, read back from its CSV logs and drawn as ``RUN/loss.png``.

TorchRL's CSV logger writes one ``step,value`` file per scalar under
``RUN/logs/<experiment>/scalars/train/``; the curve shows the flow-matching loss and its two
branch terms, each with a moving average (single steps are noisy: a fresh tau and noise per
sample).
"""

from __future__ import annotations

import csv
from pathlib import Path

__all__ = ["plot_loss_curve", "read_scalar"]

_TERMS = ("loss", "loss_man", "loss_mob")


def read_scalar(run_dir: str | Path, name: str) -> tuple[list[int], list[float]]:
    """``(steps, values)`` of scalar ``train/<name>`` from the run's CSV logs (empty if absent;
    a resumed run's rows are merged in step order, the latest value of a step kept)."""
    rows: dict[int, float] = {}
    for path in sorted(Path(run_dir).glob(f"logs/*/scalars/train/{name}.csv")):
        with open(path, newline="") as f:
            for rec in csv.reader(f):
                if len(rec) == 2:
                    rows[int(float(rec[0]))] = float(rec[1])
    steps = sorted(rows)
    return steps, [rows[s] for s in steps]


def _smooth(values: list[float], window: int) -> list[float]:
    out, acc = [], 0.0
    for i, v in enumerate(values):
        acc += v - (values[i - window] if i >= window else 0.0)
        out.append(acc / min(i + 1, window))
    return out


def plot_loss_curve(run_dir: str | Path, path: str | Path | None = None) -> Path | None:
    """Draw the loss terms of ``run_dir`` into ``path`` (default ``RUN/loss.png``); ``None`` when
    the run has logged no loss yet."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    run_dir = Path(run_dir)
    path = Path(path) if path is not None else run_dir / "loss.png"
    curves = {t: read_scalar(run_dir, t) for t in _TERMS}
    if not curves["loss"][0]:
        return None
    fig, ax = plt.subplots(figsize=(6, 3.4))
    for term, (steps, values) in curves.items():
        if not steps:
            continue
        window = max(1, len(values) // 20)
        (line,) = ax.plot(steps, _smooth(values, window), label=f"{term} (mean of {window})")
        ax.plot(steps, values, color=line.get_color(), alpha=0.2, linewidth=0.8)
    ax.set_xlabel("step")
    ax.set_ylabel("flow-matching loss")
    ax.set_yscale("log")
    ax.legend(fontsize=8)
    ax.set_title(run_dir.name, fontsize=9)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp" + path.suffix)
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)
    return path
