"""The RL run's curve: success against environment steps."""

from __future__ import annotations

from pathlib import Path
from typing import Any

__all__ = ["plot_rl_curve"]


def plot_rl_curve(summary: dict[str, Any], path: str | Path) -> Path:
    """Validation success per evaluation (suite mean and per skill) and the collected episodes'
    success (the noisy training policy) against environment steps; written atomically."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    evals = summary["iterations"]
    fig, ax = plt.subplots(figsize=(6, 3.5))
    steps = [r["env_steps"] for r in evals]
    for skill in evals[0]["skills"] if evals else []:
        ax.plot(steps, [r["skills"][skill]["mean"] for r in evals], alpha=0.5, label=skill)
    ax.plot(steps, [r["mean"] for r in evals], marker="s", color="black", lw=2, label="val mean")
    train = [
        r
        for r in summary.get("training", [])
        if r.get("episode_success") == r.get("episode_success")
    ]
    if train:
        ax.plot(
            [r["env_steps"] for r in train],
            [100 * r["episode_success"] for r in train],
            ls=":",
            color="gray",
            label="collected episodes",
        )
    ax.set_xlabel("environment steps")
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
