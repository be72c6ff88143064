"""The best DAgger iteration: selection (success, ties by return, then the earliest), early stop,
and ``OUT/best`` (kept apart from rotating checkpoints, resolved by the scripts)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from mopa_rl.checkpoints import resolve
from mopa_rl.online.best import best_index, keep_best, patience_exhausted, prune_kept, score


def _it(mean: float, *returns: float | None) -> dict[str, Any]:
    """An iteration record whose evaluation has success ``mean`` and these skills' returns."""
    skills = {f"s{i}": {"mean": mean, "mean_return": r} for i, r in enumerate(returns or (0.0,))}
    return {"eval": {"mean": mean, "skills": skills}}


def test_highest_success_wins_then_mean_return_then_the_earliest() -> None:
    assert best_index([_it(10.0, 4.0), _it(20.0, 1.0), _it(15.0, 9.0)]) == 1
    # Equal success: the macro-mean of the skills' returns decides ((1 + 5) / 2 > (2 + 3) / 2).
    assert best_index([_it(20.0, 2.0, 3.0), _it(20.0, 1.0, 5.0)]) == 1
    assert score(_it(20.0, 1.0, 5.0)["eval"]) == (20.0, 3.0)
    # Equal in both: the earliest (fewer fine-tuning steps).
    assert best_index([_it(0.0, 1.0), _it(5.0, 2.0), _it(5.0, 2.0)]) == 1
    # A skill without a recorded return (older results) ranks below any measured return.
    assert best_index([_it(5.0, None, 1.0), _it(5.0, 0.0, 0.0)]) == 1
    # Success computed in another order still ties (rounded), so the return decides.
    assert best_index([_it(0.1 + 0.2, 1.0), _it(0.3, 2.0)]) == 1
    with pytest.raises(ValueError, match="no evaluated iterations"):
        best_index([])


def test_early_stop_after_patience_iterations_without_a_new_best() -> None:
    its = [_it(10.0), _it(20.0), _it(20.0), _it(5.0)]  # best: 1 (2 ties it, earliest wins)
    assert not patience_exhausted(its[:3], 2)
    assert patience_exhausted(its, 2)  # iterations 2 and 3 brought nothing better
    assert not patience_exhausted(its, 3)
    assert not patience_exhausted(its, 0)  # off
    assert not patience_exhausted([*its, _it(20.0, 1.0)], 2)  # a tie won on return is a gain


def _checkpoint(path: Path, step: int) -> Path:
    path.mkdir(parents=True)
    (path / "model.safetensors").write_bytes(b"weights %d" % step)
    (path / "config.json").write_text("{}")
    (path / "meta.json").write_text(json.dumps({"step": step}))
    (path / "tokenizer").mkdir()
    (path / "tokenizer" / "vocab.json").write_text("{}")
    return path


def test_best_is_kept_apart_from_rotation_and_resolves_like_last(tmp_path: Path) -> None:
    out = tmp_path / "dagger"
    out.mkdir()
    step2 = _checkpoint(tmp_path / "train" / "step_2", 2)
    kept = keep_best(out, 1, step2)
    assert kept == out / "iter_1" / "checkpoint"
    assert (out / "best").is_symlink() and Path((out / "best").readlink()) == Path(
        "iter_1/checkpoint"
    )
    assert (kept / "model.safetensors").stat().st_nlink == 2  # hard links, not a second copy
    assert (kept / "tokenizer" / "vocab.json").is_file()
    # The training run rotates its checkpoints away: the best stays.
    for p in sorted(step2.rglob("*"), reverse=True):
        p.rmdir() if p.is_dir() else p.unlink()
    step2.rmdir()
    assert (out / "best" / "model.safetensors").read_bytes() == b"weights 2"
    assert resolve(out / "best") == resolve(str(out / "best")) == kept.resolve()
    # Idempotent (the source is gone, the kept copy is reused) ...
    assert keep_best(out, 1, step2) == kept
    # ... and a new best replaces the link; the former best's copy stays until pruned (a run
    # killed before recording the new best links the recorded one again).
    step6 = _checkpoint(tmp_path / "train" / "step_6", 6)
    keep_best(out, 3, step6)
    assert json.loads((out / "best" / "meta.json").read_text())["step"] == 6
    assert kept.is_dir()
    keep_best(out, 1, step2)
    assert json.loads((out / "best" / "meta.json").read_text())["step"] == 2
    keep_best(out, 3, step6)
    prune_kept(out, 3)
    assert not kept.exists() and (out / "iter_3" / "checkpoint").is_dir()
    assert not list(out.glob(".best*")) and not list(out.glob("iter_*/.*"))
    with pytest.raises(FileNotFoundError, match=r"checkpoint .* is gone"):
        keep_best(out, 1, step2)  # nothing left to keep: a clear error, the link untouched
    assert json.loads((out / "best" / "meta.json").read_text())["step"] == 6
