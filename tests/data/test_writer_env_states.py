"""The writer's ``env_states`` and ``rewards``: stored as ManiSkill's RecordEpisode stores them,
validated before anything is written, and ignored by the reader (files without them still load)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
import pytest

from mopa_rl.data import MSHABReader, MSHABTrajectoryWriter
from mopa_rl.data.synthetic import SYNTHETIC_ENV_INFO, synthetic_episode

T = 5


def _states(rng: np.random.Generator, rows: int) -> dict:
    return {
        "actors": {"apple": rng.normal(size=(rows, 13))},  # float64: stored as float32
        "articulations": {"fetch": rng.normal(size=(rows, 13 + 2 * 15))},
    }


def test_env_states_and_rewards_are_stored_and_the_reader_ignores_them(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    ep = synthetic_episode(rng, T, image_hw=(8, 8))
    states, rewards = _states(rng, T + 1), rng.random(T)
    path = tmp_path / "a.h5"
    with MSHABTrajectoryWriter(path, SYNTHETIC_ENV_INFO) as writer:
        writer.add_episode(**ep, episode_seed=3, env_states=states, rewards=rewards)
        writer.add_episode(**synthetic_episode(rng, T, image_hw=(8, 8)), episode_seed=4)
    with h5py.File(path, "r") as f:
        fetch = f["traj_0/env_states/articulations/fetch"]
        assert fetch.dtype == np.float32 and fetch.shape == (T + 1, 43)
        np.testing.assert_allclose(fetch[()], states["articulations"]["fetch"], rtol=1e-6)
        np.testing.assert_allclose(f["traj_0/rewards"][()], rewards, rtol=1e-6)
        assert f["traj_0/rewards"].dtype == np.float32
        assert "env_states" not in f["traj_1"] and "rewards" not in f["traj_1"]
    with MSHABReader(path) as reader:
        first, second = reader.read(0), reader.read(1)
    np.testing.assert_array_equal(first.robot_action, ep["actions"])
    assert second.length == T


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ({"env_states": {"actors": {"apple": np.zeros((T, 13))}}}, "env_states/actors/apple"),
        ({"rewards": np.zeros(T + 1)}, r"rewards must have shape \(5,\)"),
        ({"step_data": {"rewards": np.zeros(T)}}, "reserved key"),
    ],
)
def test_bad_env_states_or_rewards_write_nothing(tmp_path: Path, extra: dict, message: str) -> None:
    ep = synthetic_episode(np.random.default_rng(1), T, image_hw=(8, 8))
    with MSHABTrajectoryWriter(tmp_path / "b.h5", SYNTHETIC_ENV_INFO) as writer:
        with pytest.raises(ValueError, match=message):
            writer.add_episode(**ep, episode_seed=0, **extra)
        assert writer.num_episodes == 0
