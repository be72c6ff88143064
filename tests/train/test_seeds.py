"""Training seeds as an axis: argument checks and refusals of ``train_seeds`` before any process
starts (the end-to-end run is in tests/scripts/test_seed_set.py)."""

from __future__ import annotations

from pathlib import Path

import pytest
from omegaconf import OmegaConf

from mopa_rl.checkpoints import LAST, TRAINER_STATE, checkpoints_dir, seed_run_dir, step_dir
from mopa_rl.train.config import TrainConfig
from mopa_rl.train.seeds import _recipe, _seed_config, check_seeds, train_seeds


def test_seeds_and_jobs_are_checked() -> None:
    assert check_seeds([3, 0, 1], 2) == [3, 0, 1]
    for seeds in ([0, 0], [-1], [True], ["a"]):
        with pytest.raises(ValueError, match="seeds= must be distinct integers >= 0"):
            check_seeds(seeds, 1)
    for jobs in (0, -2, 1.5):
        with pytest.raises(ValueError, match="jobs= must be an integer >= 1"):
            check_seeds([0], jobs)


def _cfg(out: Path, **over) -> TrainConfig:
    cfg = OmegaConf.structured(TrainConfig)
    cfg.out = str(out)
    for k, v in over.items():
        OmegaConf.update(cfg, k, v)
    return cfg


def test_each_seed_gets_its_own_run_folder_seed_and_threads(tmp_path: Path) -> None:
    base = OmegaConf.to_container(_cfg(tmp_path, seeds=[0, 1], jobs=2), resolve=True)
    child = _seed_config(base, 1, tmp_path, threads=1, progress=False)
    assert child["train"]["seed"] == 1 and child["out"] == str(seed_run_dir(tmp_path, 1))
    assert child["seeds"] == [] and child["jobs"] == 1 and child["train"]["threads"] == 1
    assert child["train"]["progress"] is False
    recipe = _recipe(base)  # what the manifest records: shared by every seed
    assert "seed" not in recipe["train"] and not {"seeds", "jobs", "out"} & set(recipe)


def _old_run(run: Path) -> None:
    """The part of a finished run that says it exists: ``checkpoints/last`` -> a step folder."""
    step_dir(run, 4).mkdir(parents=True)
    (step_dir(run, 4) / TRAINER_STATE).write_bytes(b"")
    (checkpoints_dir(run) / LAST).symlink_to(step_dir(run, 4).name)


def test_existing_runs_are_refused_before_anything_starts(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="needs seeds"):
        train_seeds(_cfg(tmp_path / "a"))
    single = tmp_path / "single"
    _old_run(single)
    with pytest.raises(FileExistsError, match="holds a single training run"):
        train_seeds(_cfg(single, seeds=[0]))
    root = tmp_path / "set"
    _old_run(seed_run_dir(root, 1))
    with pytest.raises(FileExistsError, match=r"seed_1 already holds a run; pass resume=true"):
        train_seeds(_cfg(root, seeds=[0, 1]))
    assert not (root / "seed_0").exists() and not (root / "seeds.json").exists()
