"""SkillCycleEnv: several skill envs in one slot, switched round robin at resets."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs.utils import check_env_specs

from mopa_rl.envs import SkillCycleEnv, make_env
from mopa_rl.envs.minihab import SKILLS
from mopa_rl.envs.minihab.info_keys import info_keys_for

pytestmark = pytest.mark.sim
SKILL_IDS = ("MiniHAB-PickApple-v0", "MiniHAB-PlaceBowl-v0", "MiniHAB-OpenDrawer-v0")


def _envs(info_keys: dict | None) -> list:
    return [
        make_env(s, obs_mode="state", sim_backend="cpu", max_episode_steps=3, info_keys=info_keys)
        for s in SKILL_IDS
    ]


def test_resets_cycle_through_the_skills_and_steps_reach_the_current_one() -> None:
    env = SkillCycleEnv(_envs(info_keys_for(SKILL_IDS)))
    try:
        check_env_specs(env)
        env.set_seed(0)
        seen = []
        for _ in range(4):
            td = env.reset()
            seen.append(td["language_instruction"])
            assert env.env_id == SKILL_IDS[env.index]
            assert set(env.task_info_keys) < set(td["info"].keys())
        # check_env_specs reset once (skill 0): the next four resets play 1, 2, 0, 1.
        order = [SKILL_IDS[i] for i in (1, 2, 0, 1)]
        assert seen == [SKILLS[s].instruction for s in order]
        # Keywords reach the env switched to: the same seed replays its episode exactly.
        a = env.reset(seed=5)  # skill 2
        env.reset(), env.reset()  # skills 0, 1
        b = env.reset(seed=5)  # skill 2 again
        torch.testing.assert_close(a["observation", "state"], b["observation", "state"])
        assert int(b["episode_seed"]) == 5
        roll = env.rollout(3, auto_reset=False, tensordict=b)
        assert roll["next", "truncated"][0, -1].item()  # the held env's 3-step limit
        assert not roll["next", "info", "articulation_fraction"].isnan().any()  # OpenDrawer's
        assert env.env_ids == list(SKILL_IDS)
    finally:
        env.close()
    assert all(e.is_closed for e in env.envs)


def test_envs_with_different_specs_are_refused_naming_the_keys() -> None:
    envs = _envs(None)  # each skill's own info entries
    try:
        with pytest.raises(
            ValueError, match=r"only in the other: \[.*'obj_at_goal'.*same info_keys"
        ):
            SkillCycleEnv(envs[:2])
    finally:
        for e in envs:
            e.close()
