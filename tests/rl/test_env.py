"""One decision per chunk: discounted reward sums, early ends, and the reward modes."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.envs import TransformedEnv

from mopa_rl.rl import EXEC_CHUNK_KEY
from mopa_rl.rl.env import ChunkStep, SkillReward

from .conftest import TARGET, ToyReachEnv


def _step_reward(actions: torch.Tensor) -> torch.Tensor:
    return -(actions - TARGET).square().sum(-1)


@pytest.mark.parametrize("gamma", [1.0, 0.5])
def test_chunk_reward_is_discounted_per_env_step(gamma):
    env = TransformedEnv(ToyReachEnv(4), ChunkStep(gamma))
    td = env.reset()
    chunk = torch.randn(4, 2, 2, generator=torch.Generator().manual_seed(0))
    out = env.step(td.set(EXEC_CHUNK_KEY, chunk))
    expected = _step_reward(chunk[:, 0]) + gamma * _step_reward(chunk[:, 1])
    torch.testing.assert_close(out.get(("next", "reward")).squeeze(-1), expected)
    assert out.get(("next", "done")).all()  # the toy episode lasts 2 steps


def test_chunk_stops_where_the_episode_ends():
    env = TransformedEnv(ToyReachEnv(3), ChunkStep(0.9))
    td = env.reset()
    chunk = torch.randn(3, 4, 2, generator=torch.Generator().manual_seed(1))  # 4 > 2 steps left
    out = env.step(td.set(EXEC_CHUNK_KEY, chunk))
    expected = _step_reward(chunk[:, 0]) + 0.9 * _step_reward(chunk[:, 1])
    torch.testing.assert_close(out.get(("next", "reward")).squeeze(-1), expected)


def test_bad_gamma_is_named():
    with pytest.raises(ValueError, match=r"gamma must be in \(0, 1\]"):
        ChunkStep(0.0)
    with pytest.raises(ValueError, match="reward must be one of"):
        SkillReward("staged")


def _next(phi: float, success: bool = False, terminated: bool = False) -> TensorDict:
    return TensorDict(
        {
            "reward": torch.tensor([[phi]]),
            "success": torch.tensor([[success]]),
            "terminated": torch.tensor([[terminated]]),
        },
        batch_size=[1],
    )


def _play(mode: str, phis, gamma=0.9, bonus=1.0) -> list[float]:
    t = SkillReward(mode, gamma, bonus)
    t._reset(None, TensorDict({}, batch_size=[1]))
    out = []
    for i, phi in enumerate(phis):
        last = i == len(phis) - 1
        out.append(float(t._step(None, _next(phi, success=last, terminated=last))["reward"]))
    return out


def test_reward_modes():
    phis = [0.2, 0.5, 1.0]  # the last step succeeds (MiniHAB's normalized reward is 1 there)
    assert _play("sparse", phis) == [0.0, 0.0, 1.0]
    assert _play("dense", phis, bonus=0.5) == pytest.approx([0.2, 0.5, 1.5])
    # shaped: gamma phi' (1 - terminated) - phi + bonus; phi before the first step is 0
    assert _play("shaped", phis) == pytest.approx([0.9 * 0.2, 0.9 * 0.5 - 0.2, -0.5 + 1.0])


def test_shaped_return_telescopes_to_the_success_bonus():
    """Discounted shaped return = sparse return (+ gamma^T phi_T - phi_0 terms that vanish at a
    terminal success), whatever the path: potential shaping keeps the optimal policies."""
    gamma = 0.9
    for phis in ([0.1, 0.7, 0.3, 1.0], [0.9, 0.2, 1.0]):
        rewards = _play("shaped", phis, gamma=gamma)
        ret = sum(gamma**i * r for i, r in enumerate(rewards))
        sparse = sum(gamma**i * r for i, r in enumerate(_play("sparse", phis, gamma=gamma)))
        assert ret == pytest.approx(sparse)


def test_reset_clears_the_potential_of_reset_envs_only():
    t = SkillReward("shaped", 1.0, 0.0)
    t._reset(None, TensorDict({}, batch_size=[2]))
    t._step(
        None,
        TensorDict(
            {
                "reward": torch.tensor([[0.4], [0.6]]),
                "success": torch.zeros(2, 1, dtype=torch.bool),
                "terminated": torch.zeros(2, 1, dtype=torch.bool),
            },
            batch_size=[2],
        ),
    )
    t._reset(
        TensorDict({"_reset": torch.tensor([[True], [False]])}, batch_size=[2]),
        TensorDict({}, batch_size=[2]),
    )
    torch.testing.assert_close(t._phi, torch.tensor([[0.0], [0.6]]))
