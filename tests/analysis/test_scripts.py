"""scripts/attention_maps.py and scripts/query_analysis.py through their own entry points."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from .conftest import DEMO_FRAMES


def _png_size(path: Path) -> tuple[int, int]:
    with Image.open(path) as im:
        im.verify()  # a complete, valid PNG
    with Image.open(path) as im:
        assert im.format == "PNG"
        return im.size


def _check_attention_outputs(out: Path, frames: int) -> dict:
    pngs = sorted(out.glob("frame_*.png"))
    assert [p.name for p in pngs] == [f"frame_{i:03d}.png" for i in range(frames)]
    for p in pngs:
        w, h = _png_size(p)
        assert w > 500 and h > 300  # 3 panels x 2 cameras
    maps = np.load(out / "attention_maps.npy")
    assert maps.shape == (frames, 2, 2, 4, 4) and maps.dtype == np.float32
    assert np.isfinite(maps).all() and (maps >= 0).all() and (maps.sum((-1, -2)) <= 1).all()
    assert np.load(out / "frames.npy").shape == (frames, 2, 128, 128, 3)
    meta = json.loads((out / "attention.json").read_text())
    assert meta["layers"] == [0, 1] and meta["banks"] == {"mobile": "mobile", "manip": "manip"}
    for f in meta["frames"]:
        masses = [v for bank in f["image_mass"].values() for v in bank.values()]
        assert all(0.0 < v <= 1.0 for v in masses)
    return meta


def test_attention_maps_from_demos(run_script, tiny_run, demo_dir, cache_dir, tmp_path) -> None:
    out = tmp_path / "attn"
    proc = run_script(
        "scripts/attention_maps.py",
        f"checkpoint={tiny_run}",
        f"data_dir={demo_dir}",
        f"cache_dir={cache_dir}",
        "frames=3",
        "batch_size=2",
        f"out={out}",
    )
    assert "[attention_maps] 3 frame(s), variant mopa" in proc.stdout
    meta = _check_attention_outputs(out, 3)
    assert meta["settings"]["source"] == "demos" and all("episode_id" in f for f in meta["frames"])


@pytest.mark.sim
@pytest.mark.render
def test_attention_maps_from_a_sim_rollout(run_script, tiny_run, tmp_path) -> None:
    out = tmp_path / "attn_sim"
    run_script(
        "scripts/attention_maps.py",
        f"checkpoint={tiny_run}",
        "source=sim",
        "skill=MiniHAB-PickApple-v0",
        "steps=6",
        "frames=2",
        f"out={out}",
    )
    meta = _check_attention_outputs(out, 2)
    assert [f["step"] for f in meta["frames"]] == [0, 5]
    assert {f["episode_seed"] for f in meta["frames"]} == {1_000_000_000}  # held out


def test_query_analysis(run_script, tiny_run, demo_dir, cache_dir, tmp_path) -> None:
    out = tmp_path / "qa"
    proc = run_script(
        "scripts/query_analysis.py",
        f"checkpoint={tiny_run}",
        f"data_dir={demo_dir}",
        f"cache_dir={cache_dir}",
        "tsne_iter=250",
        f"out={out}",
    )
    assert "[query_analysis] 7 of 31 frames" in proc.stdout
    for name in ("cosine_heatmap.png", "tsne.png"):
        w, h = _png_size(out / name)
        assert w > 300 and h > 300
    data = json.loads((out / "query_analysis.json").read_text())
    frames = math.ceil(0.2 * DEMO_FRAMES)
    assert data["counts"]["frames"] == frames and data["counts"]["manip_states"] == 8 * frames
    assert data["settings"]["fraction"] == 0.2 and data["settings"]["dataset_frames"] == DEMO_FRAMES
    cos = data["mean_cosine"]
    assert set(cos) == {"manip_manip", "mobile_mobile", "cross"}
    assert all(math.isfinite(v) and -1.0 <= v <= 1.0 for v in cos.values())
    slot = np.array(data["slot_cosine"]["matrix"])
    assert slot.shape == (16, 16) and (np.abs(slot) <= 1).all()


@pytest.mark.parametrize(
    ("script", "args", "message"),
    [
        ("scripts/query_analysis.py", ["fraction=1.5"], "fraction=1.5 must lie in (0, 1]"),
        ("scripts/query_analysis.py", ["fraction=0"], "fraction=0.0 must lie in (0, 1]"),
        ("scripts/query_analysis.py", ["fraktion=0.5"], "fraktion"),  # a typo fails at start-up
        ("scripts/attention_maps.py", ["source=video"], "source must be 'demos' or 'sim'"),
    ],
)
def test_bad_settings_are_named(run_script, tiny_run, tmp_path, script, args, message) -> None:
    proc = run_script(script, f"checkpoint={tiny_run}", *args, f"out={tmp_path}", check=False)
    assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-2000:]


@pytest.mark.parametrize("script", ["scripts/query_analysis.py", "scripts/attention_maps.py"])
def test_missing_checkpoint_is_named(run_script, demo_dir, tmp_path, script) -> None:
    missing = tmp_path / "no_such_run"
    proc = run_script(
        script, f"checkpoint={missing}", f"data_dir={demo_dir}", f"out={tmp_path}", check=False
    )
    assert proc.returncode != 0 and f"checkpoint={str(missing)!r} does not exist" in proc.stderr
