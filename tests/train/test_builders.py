"""The training run's logger: a resumed run keeps logging into its own folder."""

from __future__ import annotations

import csv
import shutil
from pathlib import Path
from types import SimpleNamespace

from mopa_rl.train.builders import make_logger


def _rows(path: Path) -> list[tuple[int, float]]:
    return [(int(r[0]), float(r[1])) for r in csv.reader(path.open()) if r]


def test_resumed_logger_follows_a_moved_run_folder(tmp_path: Path) -> None:
    cfg = SimpleNamespace(logger=SimpleNamespace(backend="csv", project="mopa-rl"))
    old, new = tmp_path / "old_run", tmp_path / "new_run"
    logger = make_logger(cfg, old, None)
    logger.log_scalar("train/loss", 1.0, step=1)
    state = logger.state_dict()
    shutil.move(old, new)  # the run is moved (or copied) before it is resumed

    resumed = make_logger(cfg, new, state)
    resumed.log_scalar("train/loss", 0.5, step=2)
    resumed.flush()
    assert not old.exists()
    # The moved folder's file is continued: its history, then the resumed run's rows.
    assert list((new / "logs").rglob("loss.csv")) == [
        new / "logs" / "old_run" / "scalars" / "train" / "loss.csv"
    ]
    assert _rows(new / "logs" / "old_run" / "scalars" / "train" / "loss.csv") == [
        (1, 1.0),
        (2, 0.5),
    ]
