"""RL collectors on MiniHAB: decisions, weights pushed to the workers, rendering on demand."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from mopa_rl.keys import image_key
from mopa_rl.models import make_policy
from mopa_rl.models.config import MLPConfig, PolicyConfig
from mopa_rl.online.collection import EnvFactory
from mopa_rl.rl import CHAIN_KEY, LOG_PROB_KEY, ChainNoise, FlowNoiseActor
from mopa_rl.rl.collect import batch_stats, make_rl_collector
from mopa_rl.rl.env import RLEnvFactory

SKILLS = ["MiniHAB-OpenDrawer-v0", "MiniHAB-CloseDrawer-v0"]


def _actor(seed: int = 0) -> FlowNoiseActor:
    torch.manual_seed(seed)
    policy = make_policy(PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=16, depth=1)))
    noise = ChainNoise(policy.cfg.state_dim, policy.chunk_size, policy.embodiment.action_dim)
    return FlowNoiseActor(policy, noise).eval()


def _check_behaviour_log_prob(actor: FlowNoiseActor, data) -> None:
    """The recorded log-densities are those of ``actor``'s weights on the recorded chains."""
    flat = data.reshape(-1)
    with torch.no_grad():
        again = actor.get_dist(flat).log_prob(flat.get(CHAIN_KEY))
    torch.testing.assert_close(again, flat.get(LOG_PROB_KEY), rtol=1e-4, atol=1e-3)


@pytest.mark.sim
@pytest.mark.slow
@pytest.mark.parametrize("kind", ["sync", "ray"])
def test_rl_collector_yields_decisions_with_the_pushed_weights(kind: str) -> None:
    if kind == "ray":
        pytest.importorskip("ray")
    actor = _actor()
    collector = make_rl_collector(
        SKILLS,
        actor,
        decisions=16,
        obs_mode="state",
        gamma=0.99,
        reward="shaped",
        success_bonus=1.0,
        max_steps=10,
        seed=0,
        kind=kind,
        workers=2,
    )
    try:
        batches = iter(collector)
        data = next(batches)
        assert data.reshape(-1).shape[0] == 16
        _check_behaviour_log_prob(actor, data)
        stats = batch_stats(data)
        assert stats["decisions"] == 16 and stats["episodes"] >= 2  # 10-step episodes, 2/decision
        instructions = set(data.reshape(-1).get("language_instruction").tolist())
        assert len(instructions) == 2  # both skills, one per worker
        with torch.no_grad():  # a moderate change: huge chains lose float32 precision
            actor.policy.field[-1].bias.add_(0.3)
        collector.update_policy_weights_(TensorDict.from_module(actor))
        _check_behaviour_log_prob(actor, next(batches))
    finally:
        collector.shutdown()


@pytest.mark.sim
@pytest.mark.render
def test_a_decision_renders_only_the_observation_the_policy_reads() -> None:
    from torchrl.envs.utils import step_mdp

    slot = EnvFactory(
        SKILLS[0],
        0,
        obs_mode="rgb",
        max_steps=20,
        label=False,
        reward_mode="normalized_dense",
        render_on_demand=True,
    )
    env = RLEnvFactory(slot)()
    try:
        actor = _actor()
        base = env.base_env
        skipped: list[bool] = []
        decide = base._skips_render
        base._skips_render = lambda t: skipped.append(decide(t)) or skipped[-1]
        td = env.reset()
        for _ in range(2):
            td = env.step(actor(td))
            obs = td.get("next")
            for cam in ("fetch_head", "fetch_hand"):
                assert obs.get(image_key(cam)).float().mean() > 1.0, cam  # rendered, not zeros
            td = step_mdp(td)
        assert skipped == [True, False, True, False]  # n_exec = 2: the first step of each skips
    finally:
        env.close()
