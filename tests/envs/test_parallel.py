"""ManiSkillEnv inside ParallelEnv, Collector and MultiSyncCollector (one CPU env per process)."""

from __future__ import annotations

from functools import partial

import pytest
import torch
from torchrl.collectors import Collector, MultiSyncCollector
from torchrl.envs import ParallelEnv
from torchrl.envs.utils import check_env_specs

from mopa_rl import keys
from mopa_rl.envs import make_env

pytestmark = [pytest.mark.sim, pytest.mark.slow]

make_state_env = partial(make_env, "PickCube-v1", obs_mode="state")


def test_parallel_env_specs_rollout_and_partial_reset() -> None:
    env = ParallelEnv(2, make_state_env)
    try:
        env.set_seed(0)
        check_env_specs(env)
        td = env.reset()
        assert td.batch_size == (2, 1)
        seeds = td["episode_seed"].clone()
        assert seeds[0] != seeds[1], "workers must not replay the same episodes"
        roll = env.rollout(60, break_when_any_done=False)
        assert roll.batch_size == (2, 1, 60)
        assert roll["next", "truncated"].sum() == 2  # each worker hit its 50-step limit once
        # Partial reset: only worker 0 starts a new episode.
        td = roll[..., -1]["next"].clone()
        state_1, seeds = td[1][keys.STATE_KEY].clone(), td["episode_seed"].clone()
        td.set("_reset", torch.tensor([[[True]], [[False]]]))
        out = env.reset(td)  # updates td in place where reset
        assert out["episode_seed"][0] != seeds[0]
        assert out["episode_seed"][1] == seeds[1]
        torch.testing.assert_close(out[1][keys.STATE_KEY], state_1)
        # Explicit per-worker episode seeds replay episodes.
        a = env.reset(list_of_kwargs=[{"seed": 11}, {"seed": 12}])
        b = env.reset(list_of_kwargs=[{"seed": 11}, {"seed": 12}])
        assert a["episode_seed"].flatten().tolist() == [11, 12]
        torch.testing.assert_close(a[keys.STATE_KEY], b[keys.STATE_KEY])
    finally:
        env.close()


def test_single_process_collector() -> None:
    collector = Collector(make_state_env, policy=None, frames_per_batch=40, total_frames=80)
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    b = batches[0]
    assert b.numel() == 40
    assert b[keys.STATE_KEY].shape[-1] == 48  # PickCube's flat state layout, base joints dropped
    assert b["action"].shape[-1] == 11 and (b["action"].abs() <= 1).all()
    assert ("next", "reward") in b.keys(True)


def test_multi_sync_collector_two_workers() -> None:
    collector = MultiSyncCollector(
        [make_state_env, make_state_env],
        policy=None,
        frames_per_batch=100,
        total_frames=200,
        cat_results="stack",
    )
    try:
        batches = list(collector)
    finally:
        collector.shutdown()
    assert len(batches) == 2
    b = batches[0]
    assert b.numel() == 100 and b.shape[0] == 2
    seeds = b["episode_seed"]
    assert not torch.equal(seeds[0], seeds[1])
    assert b["next", "done"].any(), "50-step episodes must end within 50 frames per worker"
    traj = b["collector", "traj_ids"]
    assert set(traj[0].flatten().tolist()).isdisjoint(traj[1].flatten().tolist())


@pytest.mark.render
def test_parallel_env_carries_camera_frames() -> None:
    env = ParallelEnv(2, partial(make_env, "PickCube-v1", obs_mode="rgb"))
    try:
        env.set_seed(1)
        td = env.rollout(3)
    finally:
        env.close()
    head = td[keys.image_key("fetch_head")]
    assert head.shape == (2, 1, 3, 3, 128, 128) and head.dtype == torch.uint8
    assert not torch.equal(head[0], head[1])
    assert td.batch_size == (2, 1, 3)
