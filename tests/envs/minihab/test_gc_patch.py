"""MiniHAB's reset speed-up patches ManiSkill's ``gc`` module reference inside ``BaseEnv._clear``
(envs/minihab/env.py): these tests fail loudly if the upstream function it relies on changes."""

from __future__ import annotations

import gc
import inspect
from unittest import mock

import mani_skill.envs.sapien_env as sapien_env

from mopa_rl.envs.minihab import env as minihab_env


def test_upstream_clear_still_collects_through_the_module_level_gc() -> None:
    source = inspect.getsource(sapien_env.BaseEnv._clear)
    assert "gc.collect()" in source, (
        "mani_skill's BaseEnv._clear no longer calls gc.collect(): review MiniHABEnv._clear, "
        "which replaces sapien_env.gc to make that collection a young-generation one"
    )
    assert sapien_env.gc is gc, "mani_skill.envs.sapien_env no longer imports the gc module"


def test_the_stand_in_collects_young_generations_only() -> None:
    calls: list[int] = []
    with mock.patch.object(gc, "collect", side_effect=lambda g=2: calls.append(g) or 0):
        minihab_env._YoungGenerationGC.collect()
        minihab_env._YoungGenerationGC.collect(0)
    assert calls == [1, 0]
