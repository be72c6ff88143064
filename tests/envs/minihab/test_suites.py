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


def test_demo_eval_and_online_seeds_are_disjoint_and_checked() -> None:
    demo = set(splits.demo_seeds(0, 5000))
    evals = [set(splits.eval_seeds(run, 100)) for run in range(3)]
    online = set(splits.online_seeds(0, 5000))
    for a in evals:
        assert not a & demo and not a & online
    assert not evals[0] & evals[1] and not evals[1] & evals[2]
    assert not demo & online
    ranges = list(splits.SPLITS.values())
    assert all(a.stop <= b.start for a, b in itertools.pairwise(ranges))
    assert ranges[-1].stop == 2**31
    assert {splits.split_of(s) for s in (0, 1_000_000_000, 1_100_000_000)} == {
        "demo",
        "eval",
        "online",
    }
    with pytest.raises(ValueError, match="demo seeds must lie in"):
        splits.demo_seeds(999_999_990, 20)  # would run into the eval range
    with pytest.raises(ValueError, match="at most"):
        splits.eval_seeds(0, splits.EVAL_BLOCK + 1)
    assert splits.eval_seeds(1, 2) == [1_000_100_000, 1_000_100_001]
