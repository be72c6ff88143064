"""The loss curve read back from TorchRL's CSV logs (a resumed run's rows merged by step)."""

from __future__ import annotations

from pathlib import Path

from mopa_rl.train.curves import plot_loss_curve, read_scalar


def _write(run: Path, exp: str, name: str, rows: list[tuple[int, float]]) -> None:
    d = run / "logs" / exp / "scalars" / "train"
    d.mkdir(parents=True, exist_ok=True)
    (d / f"{name}.csv").write_text("".join(f"{s},{v}\n" for s, v in rows))


def test_curve_merges_resumed_logs_and_draws(tmp_path: Path) -> None:
    run = tmp_path / "run"
    assert plot_loss_curve(run) is None  # nothing logged yet
    _write(run, "a", "loss", [(50, 3.0), (100, 2.0), (150, 1.5)])
    _write(run, "b", "loss", [(150, 1.4), (200, 1.0)])  # a resumed run repeats step 150
    _write(run, "a", "loss_man", [(50, 1.0), (100, 0.8)])
    steps, values = read_scalar(run, "loss")
    assert steps == [50, 100, 150, 200] and values == [3.0, 2.0, 1.4, 1.0]
    assert read_scalar(run, "missing") == ([], [])
    png = plot_loss_curve(run)
    assert png == run / "loss.png" and png.stat().st_size > 1000
