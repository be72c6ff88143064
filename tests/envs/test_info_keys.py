"""A fixed ``("info", ...)`` key set: what each MiniHAB skill really reports, the "not applicable"
fillers, the errors for an incomplete set, and envs of different skills side by side in a
``ParallelEnv`` (which stacks their outputs)."""

from __future__ import annotations

import math
from functools import partial

import pytest
import torch
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from mopa_rl.envs import make_env
from mopa_rl.envs.maniskill_env import INFO_FILLERS
from mopa_rl.envs.minihab import SKILLS, SUITES
from mopa_rl.envs.minihab.info_keys import MINIHAB_INFO_KEYS, VERB_INFO_KEYS, info_keys_for

PICK, PLACE, OPEN = "MiniHAB-PickApple-v0", "MiniHAB-PlaceBowl-v0", "MiniHAB-OpenDrawer-v0"


def test_the_key_set_of_a_list_of_skills_is_the_union_of_their_verbs() -> None:
    assert info_keys_for(SUITES["MiniHAB-SetTable"]) == MINIHAB_INFO_KEYS
    assert list(info_keys_for([PICK])) == [
        k for k in MINIHAB_INFO_KEYS if k in VERB_INFO_KEYS["pick"]
    ]
    mixed = info_keys_for([PICK, OPEN])
    assert {"obj_dropped", "articulation_open", "articulation_fraction"} <= set(mixed)
    assert "obj_at_goal" not in mixed and "articulation_closed" not in mixed
    assert mixed["articulation_fraction"] == torch.float32 and mixed["is_grasped"] == torch.bool
    with pytest.raises(KeyError, match="'PickCube-v1' is not a MiniHAB skill"):
        info_keys_for([PICK, "PickCube-v1"])


@pytest.mark.sim
@pytest.mark.parametrize("skill", list(SKILLS))
def test_each_skill_reports_exactly_its_verbs_keys_with_the_documented_dtypes(skill: str) -> None:
    env = make_env(skill, obs_mode="state", sim_backend="cpu")
    try:
        assert set(env.task_info_keys) == set(VERB_INFO_KEYS[SKILLS[skill].verb])
        assert env.info_keys == {k: MINIHAB_INFO_KEYS[k] for k in env.task_info_keys}
    finally:
        env.close()


@pytest.mark.sim
def test_unreported_entries_hold_the_fillers_and_reported_ones_are_unchanged() -> None:
    plain = make_env(PICK, obs_mode="state", sim_backend="cpu", max_episode_steps=5)
    full = make_env(
        PICK, obs_mode="state", sim_backend="cpu", max_episode_steps=5, info_keys=MINIHAB_INFO_KEYS
    )
    try:
        check_env_specs(full)
        assert set(full.observation_spec["info"].keys()) == set(MINIHAB_INFO_KEYS)
        assert full.task_info_keys == plain.task_info_keys
        assert INFO_FILLERS[torch.bool] is False and math.isnan(INFO_FILLERS[torch.float32])
        a = plain.rollout(
            4, break_when_any_done=False, auto_reset=False, tensordict=plain.reset(seed=7)
        )
        b = full.rollout(
            4, break_when_any_done=False, auto_reset=False, tensordict=full.reset(seed=7)
        )
        for k in plain.task_info_keys:
            torch.testing.assert_close(a["next", "info", k], b["next", "info", k], equal_nan=True)
        for k in ("obj_at_goal", "articulation_open", "articulation_closed"):
            flags = b["next", "info", k]
            assert flags.dtype == torch.bool and flags.shape == (1, 4, 1) and not flags.any()
        for k in ("articulation_qpos", "articulation_fraction"):
            values = b["next", "info", k]
            assert values.dtype == torch.float32 and values.isnan().all()
        # Outputs are fresh tensors: writing into one step's filler leaves the next step's alone.
        td = full.reset()
        td["info", "obj_at_goal"].fill_(True)
        assert not full.reset()["info", "obj_at_goal"].any()
    finally:
        plain.close()
        full.close()


@pytest.mark.sim
def test_an_incomplete_or_mistyped_key_set_is_refused_with_the_key_named() -> None:
    keys = dict(MINIHAB_INFO_KEYS)
    del keys["obj_dropped"]
    with pytest.raises(ValueError, match=r"reports info entries \['obj_dropped'\]"):
        make_env(PICK, obs_mode="state", sim_backend="cpu", info_keys=keys)
    with pytest.raises(ValueError, match=r"'robot_force': \('torch.bool', 'torch.float32'\)"):
        make_env(
            PICK,
            obs_mode="state",
            sim_backend="cpu",
            info_keys={**MINIHAB_INFO_KEYS, "robot_force": torch.bool},
        )
    with pytest.raises(
        ValueError, match=r"info_keys\['extra'\] must be torch.bool or torch.float32"
    ):
        make_env(
            PICK,
            obs_mode="state",
            sim_backend="cpu",
            info_keys={**MINIHAB_INFO_KEYS, "extra": torch.int64},
        )


@pytest.mark.sim
@pytest.mark.slow
def test_parallel_env_over_two_different_skills_resets_and_steps() -> None:
    keys = info_keys_for([PLACE, OPEN])
    make = partial(
        make_env, obs_mode="state", sim_backend="cpu", max_episode_steps=6, info_keys=keys
    )
    env = ParallelEnv(2, [partial(make, PLACE), partial(make, OPEN)])
    try:
        td = env.reset(list_of_kwargs=[{"seed": 3}, {"seed": 4}])
        assert td.batch_size == (2, 1)
        assert td["language_instruction"] == [
            [SKILLS[PLACE].instruction],
            [SKILLS[OPEN].instruction],
        ]
        roll = env.rollout(8, break_when_any_done=False, auto_reset=False, tensordict=td)
        assert roll.batch_size == (2, 1, 8)
        assert roll["next", "truncated"][:, 0, 5].all()  # both hit their 6-step limit
        info = roll["next", "info"]
        assert info["articulation_fraction"][0].isnan().all()  # Place: not applicable
        assert not info["articulation_fraction"][1].isnan().any()  # Open: measured
        assert not info["obj_at_goal"][1].any()  # Open: not applicable
        assert not info["obj_dropped"][1].any()
    finally:
        env.close()
