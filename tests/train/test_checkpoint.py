"""Checkpoint files: rotation keeps the newest ``keep_last``, partial saves are cleaned up."""

from __future__ import annotations

import os
from pathlib import Path

import torch
from safetensors.torch import load_file

from mopa_rl.checkpoints import latest_checkpoint
from mopa_rl.models import MLPConfig, PolicyConfig, make_policy
from mopa_rl.train.checkpoint import (
    clean_partial_checkpoints,
    load_trainer_state,
    save_checkpoint,
)


def _policy() -> torch.nn.Module:
    torch.manual_seed(0)
    return make_policy(PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=8, depth=1)))


def _save(run: Path, policy: torch.nn.Module, step: int, keep_last: int) -> Path:
    """A checkpoint whose weights all equal ``step`` (so each file says which step wrote it)."""
    state = {k: torch.full_like(v, float(step)) for k, v in policy.state_dict().items()}
    return save_checkpoint(
        run, step, policy=policy, policy_state=state, trainer_state={"x": 1}, keep_last=keep_last
    )


def _steps(run: Path) -> list[str]:
    return sorted(p.name for p in (run / "checkpoints").iterdir())


def test_rotation_keeps_the_newest_keep_last_checkpoints(tmp_path: Path) -> None:
    policy = _policy()
    for step in (1, 2, 3, 4):
        _save(tmp_path, policy, step, keep_last=2)
    assert _steps(tmp_path) == ["last", "step_00000003", "step_00000004"]
    assert latest_checkpoint(tmp_path) == (tmp_path / "checkpoints" / "step_00000004").resolve()
    for step in (3, 4):
        weights = load_file(tmp_path / "checkpoints" / f"step_{step:08d}" / "model.safetensors")
        assert all(torch.equal(v, torch.full_like(v, float(step))) for v in weights.values())
    assert load_trainer_state(latest_checkpoint(tmp_path)) == {"x": 1, "step": 4}
    # numbered by step, not by name: step 10 is newer than step 9
    for step in (9, 10):
        _save(tmp_path, policy, step, keep_last=1)
    assert _steps(tmp_path) == ["last", "step_00000010"]
    _save(tmp_path, policy, 11, keep_last=0)  # at least one is always kept
    assert _steps(tmp_path) == ["last", "step_00000011"]


def test_resaving_a_step_replaces_it(tmp_path: Path) -> None:
    policy = _policy()
    _save(tmp_path, policy, 5, keep_last=3)
    state = {k: torch.full_like(v, -1.0) for k, v in policy.state_dict().items()}
    save_checkpoint(tmp_path, 5, policy=policy, policy_state=state, trainer_state={}, keep_last=3)
    assert _steps(tmp_path) == ["last", "step_00000005"]
    weights = load_file(tmp_path / "checkpoints" / "step_00000005" / "model.safetensors")
    assert all(torch.equal(v, torch.full_like(v, -1.0)) for v in weights.values())


def test_clean_partial_checkpoints_removes_only_what_a_killed_save_left(tmp_path: Path) -> None:
    assert clean_partial_checkpoints(tmp_path) == []  # no checkpoints folder yet
    policy = _policy()
    _save(tmp_path, policy, 1, keep_last=2)
    root = tmp_path / "checkpoints"
    partial = root / ".tmp-step_00000002-4242"  # killed while writing step 2
    partial.mkdir()
    (partial / "model.safetensors").write_bytes(b"half")
    os.symlink("step_00000002", root / ".last-4242")  # killed before the rename (dangling link)
    (root / ".last-4343").write_text("")
    removed = clean_partial_checkpoints(tmp_path)
    assert sorted(p.name for p in removed) == [
        ".last-4242",
        ".last-4343",
        ".tmp-step_00000002-4242",
    ]
    assert _steps(tmp_path) == ["last", "step_00000001"]
    assert latest_checkpoint(tmp_path).name == "step_00000001"
    assert clean_partial_checkpoints(tmp_path) == []
