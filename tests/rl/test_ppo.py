"""PPO on flow chains: the first ratio is 1, the KL term, and the toy task's optimum is reached."""

from __future__ import annotations

import copy

import pytest
import torch
from torchrl.envs import TransformedEnv

from mopa_rl.rl import ChainNoise, FlowNoiseActor, FlowPPOLoss, StateValue
from mopa_rl.rl.env import ChunkStep
from mopa_rl.rl.ppo import compute_advantage, make_gae, ppo_update

from .conftest import STATE_DIM, ToyReachEnv


def _setup(policy, seed=0, kl_coeff=0.0, batch=256):
    policy = copy.deepcopy(policy)
    env = TransformedEnv(ToyReachEnv(batch, seed=seed + 1), ChunkStep(0.99))
    actor = FlowNoiseActor(policy, ChainNoise(STATE_DIM, 4, 2, mode="learned", sigma_init=0.1))
    actor.set_seed(seed)
    critic = StateValue(policy.state_normalizer, width=64)
    reference = copy.deepcopy(actor) if kl_coeff else None
    loss = FlowPPOLoss(
        actor,
        critic,
        reference=reference,
        kl_coeff=kl_coeff,
        clip_epsilon=0.2,
        normalize_advantage=True,
        critic_coeff=0.5,
        loss_critic_type="l2",
    )
    return env, actor, critic, loss


def _batch(env, actor, critic):
    data = env.rollout(1, actor, break_when_any_done=False)
    compute_advantage(data, make_gae(critic, 0.99**2, 0.95))
    return data


def test_ratio_is_exactly_one_before_the_first_step(toy_imitation):
    env, actor, critic, loss = _setup(toy_imitation)
    data = _batch(env, actor, critic).reshape(-1)
    out = loss(data[:128])
    assert float(out["max_ratio"]) == pytest.approx(1.0, abs=1e-5)
    assert float(out["mean_ratio"]) == pytest.approx(1.0, abs=1e-6)
    assert float(out["clip_fraction"]) == 0.0
    assert float(out["kl_approx"]) == pytest.approx(0.0, abs=1e-5)


def test_kl_to_the_imitation_start_is_zero_then_grows(toy_imitation):
    env, actor, critic, loss = _setup(toy_imitation, kl_coeff=0.1)
    data = _batch(env, actor, critic)
    assert float(loss(data.reshape(-1))["kl_ref"]) == pytest.approx(0.0, abs=1e-6)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-3)
    ppo_update(data, loss, opt, epochs=4, minibatch_size=64)
    out = loss(data.reshape(-1))
    assert float(out["kl_ref"]) > 1e-3
    torch.testing.assert_close(out["loss_kl_ref"], 0.1 * out["kl_ref"])
    # the reference is frozen and not part of what the optimizer trains
    assert all(not p.requires_grad for p in loss._reference[0].parameters())
    with pytest.raises(ValueError, match="kl_coeff > 0 needs a reference actor"):
        FlowPPOLoss(actor, critic, kl_coeff=0.1)


def _success(env, actor) -> float:
    with torch.no_grad():
        data = env.rollout(1, actor, break_when_any_done=False)
    return float(data.get(("next", "success")).float().mean())


def test_ppo_moves_the_flow_policy_to_the_optimum_outside_the_demos(toy_imitation):
    """Imitation start: about 0% success (the demos act around the origin); PPO: near 100%."""
    env, actor, critic, loss = _setup(toy_imitation)
    start = _success(env, actor)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    gen = torch.Generator().manual_seed(0)
    for _ in range(80):
        data = _batch(env, actor, critic)
        ppo_update(data, loss, opt, epochs=4, minibatch_size=128, generator=gen)
    end = _success(env, actor)
    assert start <= 0.05
    assert end >= 0.9, f"success {start:.2f} -> {end:.2f}"


def test_critic_only_updates_leave_the_actor(toy_imitation):
    env, actor, critic, loss = _setup(toy_imitation)
    before = copy.deepcopy(actor.state_dict())
    data = _batch(env, actor, critic)
    opt = torch.optim.Adam(loss.parameters(), lr=1e-3)
    stats = ppo_update(data, loss, opt, epochs=2, minibatch_size=64, critic_only=True)
    assert stats["updates"] == 8 and stats["epochs"] == 2
    for key, value in actor.state_dict().items():
        assert torch.equal(value, before[key]), key


def test_target_kl_stops_the_epochs_early(toy_imitation):
    env, actor, critic, loss = _setup(toy_imitation)
    data = _batch(env, actor, critic)
    opt = torch.optim.Adam(loss.parameters(), lr=3e-2)
    stats = ppo_update(data, loss, opt, epochs=10, minibatch_size=64, target_kl=1e-6)
    assert stats["epochs"] == 1 and stats["updates"] == 4
