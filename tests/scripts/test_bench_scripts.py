"""Smoke runs of the benchmark scripts (``scripts/bench/``) and the demo viewer, through their entry points with
tiny settings (a subprocess each, as users run them): they finish and write what they promise."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _run(script: str, *overrides: str, timeout: int = 600) -> str:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / script), *overrides],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=ROOT,
    )
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-3000:]
    return proc.stdout


@pytest.mark.slow
def test_bench_train_smoke(tmp_path: Path) -> None:
    out = tmp_path / "train"
    stdout = _run(
        "bench/train.py", "steps=3", "batch_size=4", "prefetch=[0]", "threads=1", f"out={out}"
    )
    rows = json.loads((out / "bench_train.json").read_text())
    assert [r["prefetch"] for r in rows] == [0] and rows[0]["samples_per_s"] > 0
    assert 0.0 <= rows[0]["data_wait_share"] <= 1.0
    assert (out / "bench_train.md").read_text().strip() in stdout  # the printed table


@pytest.mark.sim
@pytest.mark.slow
def test_bench_env_smoke(tmp_path: Path) -> None:
    out = tmp_path / "env"
    _run(
        "bench/env.py",
        "env=pick_cube_fetch_state",
        "steps=20",
        "repeats=1",
        "collector_frames=20",
        "free_steps=30",
        "free_repeats=1",
        "free_episode=10",
        "workers=[1]",
        "modes=[state]",
        f"out={out}",
    )
    (row,) = json.loads((out / "bench_env.json").read_text())
    assert row["mode"] == "state" and row["raw_gym_steps_per_s"] > 0
    assert row["rollout_steps_per_s"] > 0 and row["collector_1w_fps"] > 0
    assert row["free_sim_us_per_step"] > 0 and row["torchrl_floor_us_per_step"] > 0
    assert set(row["torchrl_floor_variants_us_per_step"]) == {
        "all keys",
        "no instruction",
        "no info",
        "neither",
        "state, reward, done",
    }
    assert "TorchRL floor" in (out / "bench_env.md").read_text()
    assert (out / "bench_env.md").is_file()


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_bench_online_evaluation_loop_smoke(tmp_path: Path) -> None:
    out = tmp_path / "online"
    _run(
        "bench/online.py",
        "workers=[]",
        "eval_episodes=1",
        "max_steps=4",
        "n_exec=[2]",
        "robot_mesh_keep=0.25",
        "free_policy=true",
        f"out={out}",
    )
    (row,) = json.loads((out / "bench_eval.json").read_text())
    assert row["n_exec"] == 2 and row["every_step"] > 0 and row["on_demand"] > 0
    assert row["on_demand_lod"] > 0 and row["every_step_free"] > 0 and row["on_demand_free"] > 0
    text = (out / "bench_eval.md").read_text()
    assert "decimated" in text and "no model call" in text


@pytest.mark.sim
@pytest.mark.slow
def test_bench_online_times_collection_with_chunk_labels(tmp_path: Path) -> None:
    out = tmp_path / "online"
    _run(
        "bench/online.py",
        "workers=[1]",
        "frames=10",
        "max_steps=8",
        "obs_mode=state",
        "beta=1",
        "label_horizon=4",
        f"out={out}",
    )
    rows = json.loads((out / "bench_online.json").read_text())
    assert [r["workers"] for r in rows] == [1, 0]
    assert all(r["label_horizon"] == 4 and r["fps"] > 0 for r in rows)
    assert "4-step chunk labels" in (out / "bench_online.md").read_text()


@pytest.mark.sim
@pytest.mark.render
def test_show_env_writes_the_camera_strip_and_video(tmp_path: Path) -> None:
    out = tmp_path / "show"
    stdout = _run("show_env.py", "env=minihab_pick_apple", "steps=3", f"out={out}")
    assert (out / "cameras.png").stat().st_size > 0 and (out / "cameras.mp4").stat().st_size > 0
    assert "3 steps at" in stdout


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_bench_minihab_success_and_throughput_smoke(tmp_path: Path) -> None:
    out = tmp_path / "minihab"
    stdout = _run(
        "bench/minihab.py",
        "suite=MiniHAB-Drawer",
        "episodes=1",
        "demo_episodes_per_skill=1",
        "workers=[1]",
        "parts=[success,throughput,step]",
        "step_count=5",
        "step_repeats=1",
        f"out={out}",
    )
    report = json.loads((out / "bench_minihab.json").read_text())
    assert len(report["success"]) == 2 and len(report["throughput"]) == 1
    assert [r["env_id"] for r in report["step"]] == [
        "MiniHAB-OpenDrawer-v0",
        "MiniHAB-CloseDrawer-v0",
    ]
    assert all(r["read_once_us"] > 0 and r["every_read_us"] > 0 for r in report["step"])
    assert "poses read once" in stdout
    assert report["throughput"][0]["workers"] == 1 and report["throughput"][0]["per_minute"] > 0
    assert "Demonstrator success" in stdout and (out / "bench_minihab.md").is_file()


def test_bench_minihab_names_unknown_parts(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "bench" / "minihab.py"), "parts=[speed]",
         f"out={tmp_path}"],
        capture_output=True, text=True, timeout=300, cwd=ROOT,
    )  # fmt: skip
    assert (
        proc.returncode != 0
        and "parts may contain 'success', 'throughput' and 'step'" in proc.stderr
    )


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_bench_render_compares_original_and_decimated_meshes(tmp_path: Path) -> None:
    out = tmp_path / "render"
    stdout = _run(
        "bench/render.py", "keep=[0.25]", "steps=4", "repeats=1", "seeds=[3]", f"out={out}"
    )
    rows = json.loads((out / "bench_render.json").read_text())
    assert [r["robot_mesh_keep"] for r in rows] == [None, 0.25]  # the reference row is added
    assert rows[0]["mean_abs_pixel_diff"] == 0.0 and rows[0]["speedup"] == 1.0
    assert rows[1]["robot_triangles"] < rows[0]["robot_triangles"]
    assert rows[1]["mean_abs_pixel_diff"] > 0 and rows[1]["rgb_steps_per_s"] > 0
    assert (out / "frames_keep0.25.png").is_file()
    assert (out / "bench_render.md").read_text().strip() in stdout


@pytest.mark.sim
def test_bench_rl_breaks_an_iteration_down(tmp_path: Path) -> None:
    out = tmp_path / "rl"
    stdout = _run(
        "bench/rl.py",
        "obs_modes=[state]",
        "decisions=16",
        "minibatch_size=8",
        "max_steps=10",
        "eval_episodes=1",
        f"out={out}",
    )
    (row,) = json.loads((out / "bench_rl.json").read_text())
    assert row["obs_mode"] == "state" and row["env_steps"] == 32  # 16 decisions x n_exec 2
    assert row["env_steps_per_s"] > 0 and row["updates"] == 8 and row["eval_frames_per_s"] > 0
    assert sum(row["share"].values()) == pytest.approx(1.0, abs=0.02)
    assert row["share"]["rendering"] == 0.0  # state mode renders nothing
    assert (out / "bench_rl.md").read_text().strip() in stdout
