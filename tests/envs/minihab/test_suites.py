"""Suite and skill definitions, and the demo/eval seed split (no simulator needed)."""

from __future__ import annotations

import itertools

import pytest

from mopa_rl import splits
from mopa_rl.envs import list_env_ids
from mopa_rl.envs.minihab import SKILLS, SUITES, suite_skills


def test_settable_lists_the_seven_skills_with_instructions() -> None:
    assert SUITES["MiniHAB-SetTable"] == (
        "MiniHAB-PickApple-v0",
        "MiniHAB-PickBowl-v0",
        "MiniHAB-PlaceApple-v0",
        "MiniHAB-PlaceBowl-v0",
        "MiniHAB-OpenFridge-v0",
        "MiniHAB-OpenDrawer-v0",
        "MiniHAB-CloseDrawer-v0",
    )
    for env_id in suite_skills("MiniHAB-SetTable"):
        skill = SKILLS[env_id]
        assert skill.verb in skill.instruction and skill.obj in skill.instruction
    with pytest.raises(KeyError, match="known suites"):
        suite_skills("MiniHAB-Nope")


def test_sub_suites_are_parts_of_settable() -> None:
    assert suite_skills("MiniHAB-Pick") == ("MiniHAB-PickApple-v0", "MiniHAB-PickBowl-v0")
    assert suite_skills("MiniHAB-Place") == ("MiniHAB-PlaceApple-v0", "MiniHAB-PlaceBowl-v0")
    for name, skills in SUITES.items():
        assert set(skills) <= set(SUITES["MiniHAB-SetTable"]), name


def test_importing_mopa_rl_envs_registers_the_minihab_ids() -> None:
    assert set(SUITES["MiniHAB-SetTable"]) <= set(list_env_ids()["minihab"])


def test_demo_val_test_and_online_seeds_are_disjoint_and_checked() -> None:
    demo = set(splits.demo_seeds(0, 5000))
    online = set(splits.online_seeds(0, 5000))
    evals = {
        split: [set(splits.eval_seeds(run, 100, split)) for run in range(3)]
        for split in ("val", "test")
    }
    blocks = [block for runs in evals.values() for block in runs]
    for a in blocks:
        assert not a & demo and not a & online
    # Every evaluation block (3 runs x 2 splits) is disjoint from every other.
    assert all(not a & b for a, b in itertools.combinations(blocks, 2))
    assert not demo & online
    ranges = list(splits.SPLITS.values())
    assert all(a.stop <= b.start for a, b in itertools.pairwise(ranges))
    assert ranges[0].start == 0 and ranges[-1].stop == 2**31
    assert [splits.split_of(s) for s in (0, 900_000_000, 1_000_000_000, 1_100_000_000)] == [
        "demo",
        "test",
        "val",
        "online",
    ]
    with pytest.raises(ValueError, match="demo seeds must lie in"):
        splits.demo_seeds(899_999_990, 20)  # would run into the test range
    with pytest.raises(ValueError, match="at most"):
        splits.eval_seeds(0, splits.EVAL_BLOCK + 1)
    # val is the range every recipe so far was tuned on (it was called "eval"); it is the default.
    assert splits.eval_seeds(1, 2) == [1_000_100_000, 1_000_100_001]
    assert splits.eval_seeds(1, 2, "val") == splits.eval_seeds(1, 2)
    assert splits.eval_seeds(0, 2, "test") == [900_000_000, 900_000_001]
    for bad in ("eval", "demo", "online"):
        with pytest.raises(ValueError, match=r"evaluation split must be one of \['val', 'test'\]"):
            splits.eval_seeds(0, 1, bad)
