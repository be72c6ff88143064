"""The ablation runner: commands, the table's arithmetic, and scripts/ablate.py end to end
(two variants, resume, a failing variant that leaves the others intact)."""

from __future__ import annotations

import csv
import json
import os
import shutil
from pathlib import Path

import pytest
from PIL import Image

from mopa_rl.analysis.ablation import (
    AblationSettings,
    VariantOutcome,
    available_variants,
    check_variants,
    retarget_paths,
    train_command,
)
from mopa_rl.analysis.ablation_table import ablation_rows, markdown_table

from .conftest import ROOT

SKILL = "MiniHAB-PickApple-v0"


def test_paths_written_into_the_temporary_eval_folder_point_at_the_final_one(
    tmp_path: Path,
) -> None:
    tmp, final = tmp_path / "v" / "eval.tmp", tmp_path / "v" / "eval"
    (tmp / "videos").mkdir(parents=True)
    episode = {"skill": SKILL, "success": False, "video": str(tmp / "videos" / "ep0.mp4")}
    (tmp / "episodes.jsonl").write_text(json.dumps(episode) + "\n")
    (tmp / "results.json").write_text(json.dumps({"mean": 0.0}))
    retarget_paths(tmp, final)
    os.replace(tmp, final)
    moved = json.loads((final / "episodes.jsonl").read_text())
    assert moved["video"] == str(final / "videos" / "ep0.mp4")
    assert json.loads((final / "results.json").read_text()) == {"mean": 0.0}
    assert not list(final.glob(".*tmp*")), "no temporary file is left behind"


def test_variants_are_the_config_files_and_bad_names_are_named() -> None:
    known = available_variants(ROOT / "configs")
    assert {"mopa", "direct_vlm", "shared_query", "queries_4", "queries_16"} <= set(known)
    check_variants(["mopa", "queries_4"], known)
    with pytest.raises(ValueError, match=r"variants: unknown variant\(s\) \['no_such_variant'\]"):
        check_variants(["mopa", "no_such_variant"], known)
    with pytest.raises(ValueError, match="more than once"):
        check_variants(["mopa", "mopa"], known)
    with pytest.raises(ValueError, match="empty"):
        check_variants([], known)


def test_every_variant_gets_the_same_data_seeds_and_budget(tmp_path) -> None:
    s = AblationSettings(
        SKILL, "/d", steps=7, batch_size=5, seed=3, train_overrides=("optim.lr=1e-3",)
    )
    cmds = {
        v: train_command(s, v, tmp_path / v, ROOT / "scripts", False) for v in ("mopa", "queries_4")
    }
    shared = [a for a in cmds["mopa"] if "variant" not in a and "out=" not in a]
    assert shared == [a for a in cmds["queries_4"] if "variant" not in a and "out=" not in a]
    same = ["experiment=quickstart", "data.dir=/d", "train.steps=7", "data.batch_size=5"]
    same += ["train.seed=3", "data.seed=3", "optim.lr=1e-3", "train.progress=false"]
    assert set(same) <= set(shared)
    assert "+model/variant=queries_4" in cmds["queries_4"]
    assert "resume=true" in train_command(s, "mopa", tmp_path, ROOT / "scripts", True)


def _fake_variant(
    root: Path, variant: str, success: list[float], returns: list[float]
) -> VariantOutcome:
    """A finished variant folder: eval/results.json + episodes.jsonl and train/config.json."""
    vdir = root / variant
    (vdir / "eval").mkdir(parents=True)
    (vdir / "train").mkdir()
    skills = {
        f"S{i}": {"mean": m, "std": 0.0, "runs": [m], "episodes": 1} for i, m in enumerate(success)
    }
    mean = sum(success) / len(success)
    (vdir / "eval" / "results.json").write_text(json.dumps({"mean": mean, "skills": skills}))
    eps = [{"skill": f"S{i}", "ret": r} for i, r in enumerate(returns)]
    (vdir / "eval" / "episodes.jsonl").write_text("".join(json.dumps(e) + "\n" for e in eps))
    cfg = {
        "train": {"steps": 4, "seed": 0},
        "data": {"batch_size": 8},
        "model": {"variant": variant, "queries_per_bank": 8},
    }
    (vdir / "train" / "config.json").write_text(json.dumps(cfg))
    return VariantOutcome(variant, "done", vdir, {"train_s": 1.0, "eval_s": 2.0})


def test_table_deltas_are_variant_minus_reference(tmp_path) -> None:
    outcomes = [
        _fake_variant(tmp_path, "mopa", [100.0, 50.0], [3.0, 1.0]),
        _fake_variant(tmp_path, "shared_query", [50.0, 0.0], [1.0, 2.0]),
        VariantOutcome(
            "direct_vlm", "failed", tmp_path / "direct_vlm", {}, "train failed (exit 1)"
        ),
    ]
    rows = ablation_rows(outcomes, "mopa")
    assert [r["variant"] for r in rows] == ["shared_query", "direct_vlm", "mopa"]  # reference last
    shared, failed, ref = rows
    assert ref["success"] == 75.0 and ref["mean_return"] == 2.0 and ref["delta_success"] is None
    assert shared["delta_success"] == -50.0 and shared["delta_return"] == -0.5
    assert failed["success"] is None and failed["error"].startswith("train failed")
    table = markdown_table(rows, "mopa")
    assert "| Shared Query | 25.0 | ↓ 50.0 | 1.50 | ↓ 0.50 |" in table
    assert "| Direct VLM Conditioning | failed |" in table
    assert "| **MoPA w/ Queries per bank = 8** | 75.0 | -- | 2.00 | -- |" in table


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_ablate_trains_evaluates_resumes_and_isolates_failures(
    run_script, demo_dir, cache_dir, tmp_path
) -> None:
    out = tmp_path / "ablation"
    args = [
        f"data_dir={demo_dir}",
        f"cache_dir={cache_dir}",
        f"suite={SKILL}",
        "steps=2",
        "batch_size=4",
        "eval_episodes=1",
        "eval_workers=1",
        "eval_max_steps=3",
        'train_overrides=["train.threads=1"]',
    ]
    run_script("scripts/ablate.py", *args, "variants=[mopa,shared_query]", f"out={out}")
    for v in ("mopa", "shared_query"):
        status = json.loads((out / v / "status.json").read_text())
        assert status["status"] == "done" and status["settings"]["steps"] == 2
        assert (out / v / "train" / "checkpoints" / "last" / "model.safetensors").is_file()
        assert (
            json.loads((out / v / "eval" / "results.json").read_text())["protocol"]["max_steps"]
            == 3
        )
        assert not (out / v / "eval.tmp").exists()
    data = json.loads((out / "results.json").read_text())
    assert [r["variant"] for r in data["rows"]] == ["shared_query", "mopa"]
    for r in data["rows"]:
        assert 0.0 <= r["success"] <= 100.0 and r["steps"] == 2 and r["batch_size"] == 4
        assert r["mean_return"] == pytest.approx(r["skills"][SKILL]["mean_return"])
    assert data["rows"][0]["delta_return"] == pytest.approx(
        data["rows"][0]["mean_return"] - data["rows"][1]["mean_return"]
    )
    with open(out / "results.csv") as f:
        assert [r["variant"] for r in csv.DictReader(f)] == ["shared_query", "mopa"]
    assert "| Shared Query |" in (out / "results.md").read_text()
    with Image.open(out / "ablation.png") as im:
        assert im.format == "PNG" and im.size[0] > 500

    # Rerun: both variants are finished, nothing is trained or evaluated again.
    stamp = os.stat(out / "mopa" / "eval" / "results.json").st_mtime_ns
    again = run_script("scripts/ablate.py", *args, "variants=[mopa,shared_query]", f"out={out}")
    assert again.stdout.count("already done, skipped") == 2
    assert os.stat(out / "mopa" / "eval" / "results.json").st_mtime_ns == stamp

    # A variant whose training breaks (a dangling checkpoints/last) fails alone and is reported.
    other = tmp_path / "with_failure"
    shutil.copytree(out / "mopa", other / "mopa", symlinks=True)
    broken = other / "queries_4" / "train" / "checkpoints"
    broken.mkdir(parents=True)
    (broken / "last").symlink_to("step_00000009")
    proc = run_script(
        "scripts/ablate.py", *args, "variants=[queries_4,mopa]", f"out={other}", check=False
    )
    assert proc.returncode == 1 and "failed variant(s): ['queries_4']" in proc.stderr
    status = json.loads((other / "queries_4" / "status.json").read_text())
    assert status["status"] == "failed" and status["stage"] == "train"
    assert "not a complete checkpoint" in status["error"]
    table = (other / "results.md").read_text()
    assert "| MoPA w/ Queries per bank = 4 | failed |" in table
    assert "**MoPA w/ Queries per bank = 8**" in table
    assert os.stat(other / "mopa" / "eval" / "results.json").st_mtime_ns == stamp  # untouched


def test_ablate_refuses_unknown_variants_and_missing_data(run_script, demo_dir, tmp_path) -> None:
    proc = run_script(
        "scripts/ablate.py",
        f"data_dir={demo_dir}",
        "variants=[mopa,bogus]",
        f"out={tmp_path}",
        check=False,
    )
    assert proc.returncode != 0 and "unknown variant(s) ['bogus']" in proc.stderr
    proc = run_script(
        "scripts/ablate.py", f"data_dir={tmp_path / 'none'}", f"out={tmp_path}", check=False
    )
    assert (
        proc.returncode != 0 and "data_dir=" in proc.stderr and "is not a directory" in proc.stderr
    )
