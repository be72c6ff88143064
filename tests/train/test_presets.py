"""Experiment presets compose into the recipes docs/results.md measured."""

from __future__ import annotations

from pathlib import Path

from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

from mopa_rl.train.config import register_train_configs

ROOT = Path(__file__).resolve().parents[2]


def _compose(*overrides: str) -> dict:
    register_train_configs()
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return OmegaConf.to_container(compose("train", overrides=["out=x", *overrides]))


def test_group_preset_is_the_cpu_recipe_at_8000_steps() -> None:
    cpu = _compose("experiment=minihab_cpu")
    group = _compose("experiment=minihab_cpu_group", "suite=MiniHAB-Pick")
    assert (group["train"]["steps"], group["train"]["checkpoint_every"]) == (8000, 1000)
    assert group["suite"] == "MiniHAB-Pick"
    # everything else is minihab_cpu's: model, data, optimizer, augmentation, EMA
    for cfg in (cpu, group):
        del cfg["train"]["steps"], cfg["train"]["checkpoint_every"], cfg["suite"]
    assert group == cpu
    assert cpu["model"]["decoder"]["state_encoder"] == "mlp" and cpu["optim"]["lr"] == 1e-3
