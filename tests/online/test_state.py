"""DAgger's typed state: JSON round trips, older files, clear errors."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mopa_rl.online.state import BestRecord, DaggerState, IterationRecord

REPORT = {"mean": 40.0, "skills": {"A": {"mean": 40.0, "mean_return": 1.5}}}


def _state() -> DaggerState:
    start = IterationRecord(0, None, {}, REPORT, checkpoint="/runs/imitation/step_1")
    first = IterationRecord(
        1,
        0.5,
        {"rollouts": 4, "successful": 1, "per_skill": {"A": {"rollouts": 4, "successes": 1}}},
        {**REPORT, "mean": 55.0},
        checkpoint="/runs/d/train/checkpoints/step_2",
        train={"steps": 2, "final_loss": 0.25},
    )
    best = BestRecord(1, "/runs/d/iter_1/checkpoint", first.checkpoint or "", 55.0, 1.5)
    return DaggerState("/runs/imitation/step_1", "/runs/imitation", 1, 3, [start, first], best)


def test_state_round_trips_through_its_json_file(tmp_path: Path) -> None:
    state = _state()
    state.save(tmp_path / "state.json")
    raw = json.loads((tmp_path / "state.json").read_text())
    # The keys earlier runs wrote, and no others: iteration 0 has neither train nor a beta.
    assert set(raw) == {
        "checkpoint",
        "checkpoint_arg",
        "finished",
        "appended_episodes",
        "iterations",
        "best",
    }
    assert set(raw["iterations"][0]) == {"iteration", "beta", "collected", "eval", "checkpoint"}
    assert raw["iterations"][1]["train"] == {"steps": 2, "final_loss": 0.25}
    assert DaggerState.load(tmp_path / "state.json") == state
    assert not list(tmp_path.glob("*.tmp"))


def test_older_state_without_checkpoints_or_best_still_loads(tmp_path: Path) -> None:
    old = {
        "checkpoint": "/runs/imitation/step_1",
        "finished": 0,
        "appended_episodes": 0,
        "iterations": [{"iteration": 0, "beta": None, "collected": {}, "eval": REPORT}],
    }
    (tmp_path / "state.json").write_text(json.dumps(old))
    state = DaggerState.load(tmp_path / "state.json")
    assert state.checkpoint_arg == old["checkpoint"] and state.best is None
    assert state.iterations[0].checkpoint is None and state.records() == old["iterations"]


def test_a_broken_state_file_is_named_in_the_error(tmp_path: Path) -> None:
    path = tmp_path / "state.json"
    path.write_text(json.dumps({"checkpoint": "x", "finished": 0}))
    with pytest.raises(ValueError, match=r"state\.json: not a DAgger state"):
        DaggerState.load(path)
    path.write_text(json.dumps({**_state().to_dict(), "iterations": [{"iteration": 1}]}))
    with pytest.raises(ValueError, match="lacks the key 'beta'"):
        DaggerState.load(path)
    path.write_text("{")
    with pytest.raises(ValueError, match=r"state\.json: not valid JSON"):
        DaggerState.load(path)
