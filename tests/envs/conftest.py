"""Shared envs for the env-layer tests (building one costs 2-6 s, so they are module-scoped)."""

from __future__ import annotations

from collections.abc import Iterator

import pytest

from mopa_rl.envs import ManiSkillEnv, make_env

ENV_ID = "PickCube-v1"  # built into ManiSkill, supports Fetch, needs no downloaded assets


@pytest.fixture(scope="module")
def state_env() -> Iterator[ManiSkillEnv]:
    env = make_env(ENV_ID, obs_mode="state", seed=0)
    yield env
    env.close()


@pytest.fixture(scope="module")
def rgb_env() -> Iterator[ManiSkillEnv]:
    env = make_env(ENV_ID, obs_mode="rgbd", seed=0)
    yield env
    env.close()
