"""Chunk-consistent labels (DemonstratorLabel(horizon=H)): each visited state's label chunk is
the demonstrator's own next H actions from that state, and labelling leaves the driven env's
episode bit for bit as it is without a label."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from mopa_rl.envs import make_demonstrator, make_env
from mopa_rl.envs.minihab import DEMONSTRATOR_ACTION_KEY, DemonstratorLabel
from mopa_rl.keys import DEMONSTRATOR_CHUNK_KEY, DEMONSTRATOR_CHUNK_STEPS_KEY

OPEN = "MiniHAB-OpenDrawer-v0"
SEED = 1_000_000_011


def _random_actions(n: int) -> list[torch.Tensor]:
    """A learner's stand-in: seeded actions that take the robot off the demonstrator's path."""
    g = torch.Generator().manual_seed(0)
    return [(torch.rand(1, 11, generator=g) * 2 - 1) * 0.5 for _ in range(n)]


@pytest.mark.sim
@pytest.mark.render
def test_labelling_chunks_leaves_the_driven_episode_bit_for_bit_unchanged() -> None:
    labelled = TransformedEnv(make_env(OPEN, obs_mode="rgb"), DemonstratorLabel(horizon=4))
    plain = make_env(OPEN, obs_mode="rgb")
    try:
        a, b = labelled.reset(seed=SEED), plain.reset(seed=SEED)
        assert a[DEMONSTRATOR_CHUNK_KEY].shape == (1, 4, 11)
        for action in _random_actions(6):
            a = labelled.step(a.set("action", action))
            b = plain.step(b.set("action", action))
            for key in b["next", "observation"].keys(True, True):
                assert torch.equal(a["next", "observation", key], b["next", "observation", key]), (
                    key
                )
            a, b = step_mdp(a), step_mdp(b)
    finally:
        labelled.close()
        plain.close()


@pytest.mark.sim
def test_a_label_chunk_is_what_the_demonstrator_then_does_from_that_state() -> None:
    env = TransformedEnv(
        make_env(OPEN, obs_mode="state", max_episode_steps=14), DemonstratorLabel(horizon=4)
    )
    try:
        check_env_specs(env, seed=SEED)
        td = env.reset(seed=SEED)
        for action in _random_actions(10):  # a learner's state, 4 steps before the time limit
            td = step_mdp(env.step(td.set("action", action)))
        chunk, steps = td[DEMONSTRATOR_CHUNK_KEY][0], td[DEMONSTRATOR_CHUNK_STEPS_KEY][0]
        assert int(steps) == 4
        torch.testing.assert_close(chunk[0], td[DEMONSTRATOR_ACTION_KEY][0], atol=1e-3, rtol=0)
        # The demonstrator now acts in this very env: its actions are the chunk (up to the
        # float rounding a restored state carries) and the chunk labels seen on the way shrink
        # to the time limit, padding with the last action.
        demonstrator = make_demonstrator(env.base_env)
        own = []
        for k in range(4):
            td = demonstrator(td)
            own.append(td["action"][0].clone())
            td = env.step(td)
            if k == 1:
                nxt = td["next"]
                assert int(nxt[DEMONSTRATOR_CHUNK_STEPS_KEY][0]) == 2
                late = nxt[DEMONSTRATOR_CHUNK_KEY][0]
                assert torch.equal(late[2], late[1]) and torch.equal(late[3], late[1])
            td = step_mdp(td)
        torch.testing.assert_close(torch.stack(own), chunk, atol=1e-3, rtol=0)
    finally:
        env.close()


def test_a_chunk_label_needs_a_positive_horizon() -> None:
    with pytest.raises(ValueError, match="horizon must be >= 1, got 0"):
        DemonstratorLabel(horizon=0)
