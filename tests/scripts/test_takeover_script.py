"""scripts/takeover.py as a user runs it: the demonstrator as its own learner (every takeover of
its successful episode succeeds), the files it writes, and bad input refused before any episode."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from mopa_rl.splits import eval_seeds

PICK = "MiniHAB-PickApple-v0"


@pytest.mark.sim
@pytest.mark.slow
def test_the_script_writes_the_table_and_every_probe(run_script, tmp_path: Path) -> None:
    out = tmp_path / "takeover"
    proc = run_script(
        "scripts/takeover.py", "policy=demonstrator", f"suite={PICK}", "episodes=1", "every=40",
        "workers=1", f"out={out}",
    )  # fmt: skip
    doc = json.loads((out / "takeover.json").read_text())
    assert doc["split"] == "val" and doc["seeds"] == eval_seeds(0, 1, "val")
    (episode,) = doc["episodes"]
    assert episode["success"] and [p["step"] for p in episode["points"]] == list(
        range(0, episode["steps"], 40)
    )
    assert doc["summary"][PICK]["takeover"]["rate"] == 100.0
    assert f"| {PICK} | 100% " in proc.stdout and (out / "takeover.md").is_file()
    assert "[takeover] val split, a takeover every 40 steps" in proc.stdout


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["checkpoint=/nonexistent/run"], "checkpoint='/nonexistent/run' does not exist"),
        (["policy=demonstrator", "checkpoint=/x"], "policy=demonstrator takes no checkpoint="),
        (["policy=demonstrator", "every=0"], "every and episodes must be >= 1, got every=0"),
        (["policy=demonstrator", "split=train"], "split"),
        (["policy=demonstrator", "budget=all"], "budget must be one of"),
    ],
)
def test_bad_input_is_refused_with_the_key_it_names(
    run_script, tmp_path: Path, args: list[str], message: str
) -> None:
    proc = run_script("scripts/takeover.py", *args, f"out={tmp_path / 'o'}", ok=False)
    assert proc.returncode != 0 and message in proc.stderr, proc.stderr[-2000:]
    assert not (tmp_path / "o" / "takeover.json").exists()
