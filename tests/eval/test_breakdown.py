"""The failure breakdown: per-episode tracking of each check and the per-skill rates, on
hand-built episodes whose answers are counted by hand."""

from __future__ import annotations

import json
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from mopa_rl.eval.breakdown import CheckTracker, skill_breakdown
from mopa_rl.eval.report import EpisodeResult, breakdown_table, summarize, write_report


def _step(grasped: bool, static: bool, success: bool, fraction: float, filler: bool = True):
    info = {
        "is_grasped": torch.tensor([[grasped]]),
        "is_static": torch.tensor([[static]]),
        "articulation_fraction": torch.tensor([[fraction]]),
        "obj_at_goal": torch.tensor([[filler]]),  # a suite-wide filler this task does not report
    }
    return TensorDict(
        {
            "info": TensorDict(info, [1]),
            "success": torch.tensor([[success]]),
            "fail": torch.tensor([[False]]),
        },
        [1],
    )


def _track(steps, keys=("is_grasped", "is_static", "articulation_fraction")):
    tracker = CheckTracker()
    for t, s in enumerate(steps, start=1):
        tracker.update(t, _step(*s), keys)
    return tracker.to_dict()


# Episode A: grasps at step 2, lets go at 4; static only at step 3; joint 0.1 -> 0.6 -> 0.3.
EPISODE_A = [(False, False, False, 0.1), (True, False, False, 0.6), (True, True, False, 0.5),
             (False, False, False, 0.3)]  # fmt: skip
# Episode B: grasped from step 1, static and successful at the last step.
EPISODE_B = [(True, False, False, 0.2), (True, True, True, 0.9)]


def test_tracker_records_ever_end_first_and_values() -> None:
    checks, values = _track(EPISODE_A)
    assert list(checks) == ["is_grasped", "is_static", "success", "fail"]  # task checks first
    assert checks["is_grasped"] == {"ever": True, "end": False, "first": 2}
    assert checks["is_static"] == {"ever": True, "end": False, "first": 3}
    assert checks["success"] == {"ever": False, "end": False, "first": None}
    assert values["articulation_fraction"] == {"end": pytest.approx(0.3), "max": pytest.approx(0.6)}
    assert "obj_at_goal" not in checks  # not the task's: not rated


def test_skill_rates_are_counted_over_episodes() -> None:
    rates = skill_breakdown([_track(EPISODE_A), _track(EPISODE_B)])
    assert rates["is_grasped"] == {"ever": 100.0, "end": 50.0, "first_step": 1.5}
    assert rates["is_static"] == {"ever": 100.0, "end": 50.0, "first_step": 2.5}
    assert rates["success"] == {"ever": 50.0, "end": 50.0, "first_step": 2.0}
    assert rates["fail"]["ever"] == 0.0 and rates["fail"]["first_step"] is None
    frac = rates["values"]["articulation_fraction"]
    assert frac["max"] == pytest.approx((0.6 + 0.9) / 2) and frac["end"] == pytest.approx(0.6)


def test_reports_carry_the_breakdown(tmp_path: Path) -> None:
    episodes = []
    for i, steps in enumerate([EPISODE_A, EPISODE_B, EPISODE_B]):
        checks, values = _track(steps)
        ok = checks["success"]["ever"]
        episodes.append(
            EpisodeResult("MiniHAB-OpenDrawer-v0", 0, i, ok, len(steps), 1.0, None, checks, values)
        )
    report = summarize("policy", episodes)
    b = report.skills[0].breakdown
    assert b["is_grasped"]["end"] == pytest.approx(200 / 3) and b["success"][
        "ever"
    ] == pytest.approx(200 / 3)
    table = breakdown_table([report])
    assert "| policy | OpenDrawer | is_grasped 100 / 67 (t=1) ·" in table
    assert "articulation_fraction max 0.80 / end 0.70" in table
    paths = write_report(tmp_path, [report], episodes)
    saved = json.loads(paths["json"].read_text())
    assert saved["skills"]["MiniHAB-OpenDrawer-v0"]["breakdown"]["is_static"]["ever"] == 100.0
    assert "## Where episodes fail" in paths["md"].read_text()
    assert paths["breakdown_png"].is_file()
    line = json.loads(paths["episodes"].read_text().splitlines()[0])
    assert line["checks"]["is_grasped"]["first"] == 2  # episodes.jsonl keeps each episode's record


@pytest.mark.sim
def test_runner_tracks_the_tasks_checks_in_a_real_episode() -> None:
    from mopa_rl.eval.runner import EpisodeSpec, run_episodes

    (r,) = run_episodes([EpisodeSpec("MiniHAB-PickApple-v0", 0, 1_000_000_003)], None)
    assert r.success and r.checks["success"] == {"ever": True, "end": True, "first": r.steps}
    grasp = r.checks["is_grasped"]
    assert grasp["ever"] and grasp["end"] and 1 < grasp["first"] < r.steps
    assert {"ee_rest", "robot_rest", "is_static", "cumulative_force_within_limit"} <= set(r.checks)
    assert "robot_cumulative_force" in r.values  # float entries: final and largest value
