"""The noisy chain's log-density against an independent computation, seeding and gradients."""

from __future__ import annotations

import copy

import pytest
import torch
from tensordict import TensorDict
from torch.distributions import Normal

from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_KEY, STATE_KEY
from mopa_rl.rl import CHAIN_KEY, EXEC_CHUNK_KEY, LOG_PROB_KEY, ChainNoise, FlowNoiseActor
from mopa_rl.rl.chain import chain_log_prob, sample_chain

from .conftest import STATE_DIM


def _obs(n: int, seed: int = 0) -> TensorDict:
    gen = torch.Generator().manual_seed(seed)
    return TensorDict({STATE_KEY: torch.randn(n, STATE_DIM, generator=gen)}, batch_size=[n])


def _reference_log_prob(policy, noise, obs, chain):
    """Sum of per-step Gaussian log-densities of a hand-built chain, step by step."""
    cond = policy.encode(obs)
    k_steps = policy.cfg.num_inference_steps
    total = Normal(0.0, 1.0).log_prob(chain[:, 0]).sum(dim=(-2, -1))
    for k in range(k_steps):
        x = chain[:, k]
        tau = torch.full((x.shape[0],), k / k_steps)
        u_man, u_mob = policy.velocity(cond, x[..., :1], x[..., 1:], tau)
        mean = x + torch.cat([u_man, u_mob], dim=-1) / k_steps
        std = noise(cond.get("state"), x, tau)
        total = total + Normal(mean, std).log_prob(chain[:, k + 1]).sum(dim=(-2, -1))
    return total


@pytest.mark.parametrize("mode", ["fixed", "learned"])
def test_log_prob_matches_hand_built_chain(toy_imitation, mode):
    policy = toy_imitation
    noise = ChainNoise(STATE_DIM, 4, 2, mode=mode, sigma_init=0.1)
    if mode == "learned":  # move the noise network off its constant start
        with torch.no_grad():
            for p in noise.parameters():
                p.add_(0.3 * torch.randn_like(p))
    obs = _obs(6)
    # A chain that no sampler produced: arbitrary points, so nothing cancels by construction.
    chain = torch.randn(6, 5, 4, 2, generator=torch.Generator().manual_seed(3))
    with torch.no_grad():
        expected = _reference_log_prob(policy, noise, obs, chain)
        got = chain_log_prob(policy, noise, policy.encode(obs), chain)
    torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-3)


def test_sampled_log_prob_is_the_chain_density_and_seeded(toy_imitation):
    policy = toy_imitation
    noise = ChainNoise(STATE_DIM, 4, 2, mode="learned", sigma_init=0.1)
    cond = policy.encode(_obs(5))
    with torch.no_grad():
        chain, log_prob = sample_chain(policy, noise, cond, torch.Generator().manual_seed(7))
        again, _ = sample_chain(policy, noise, cond, torch.Generator().manual_seed(7))
        other, _ = sample_chain(policy, noise, cond, torch.Generator().manual_seed(8))
        torch.testing.assert_close(chain_log_prob(policy, noise, cond, chain), log_prob)
    assert chain.shape == (5, 5, 4, 2)
    assert torch.equal(chain, again) and not torch.equal(chain, other)
    # Each transition's residual is the injected noise: std sigma_init at the start.
    cond_mean = chain[:, 1:] - chain[:, :-1]
    assert cond_mean.std() > 0.05


def test_fixed_noise_steps_match_deterministic_flow_in_the_limit(toy_imitation):
    """With sigma -> 0 the chain's last element is the policy's own Euler sample."""
    policy = toy_imitation
    noise = ChainNoise(STATE_DIM, 4, 2, mode="fixed", sigma_init=1e-6, sigma_min=1e-6)
    obs = _obs(4)
    gen_a, gen_b = torch.Generator().manual_seed(1), torch.Generator().manual_seed(1)
    with torch.no_grad():
        chain, _ = sample_chain(policy, noise, policy.encode(obs), gen_a)
        x0 = torch.randn(4, 4, 2, generator=gen_b)
        from mopa_rl.models.euler import euler_sample

        cond = policy.encode(obs)
        man, mob = euler_sample(
            lambda m, b, t: policy.velocity(cond, m, b, t), x0[..., :1], x0[..., 1:], 4
        )
    torch.testing.assert_close(chain[:, -1], torch.cat([man, mob], -1), atol=1e-4, rtol=0)


def test_log_prob_gradients_reach_field_and_noise(toy_imitation):
    policy = copy.deepcopy(toy_imitation)
    noise = ChainNoise(STATE_DIM, 4, 2, mode="learned")
    obs = _obs(3)
    with torch.no_grad():
        chain, _ = sample_chain(policy, noise, policy.encode(obs))
    chain_log_prob(policy, noise, policy.encode(obs), chain).sum().backward()
    assert all(p.grad is not None and p.grad.abs().sum() > 0 for p in policy.field.parameters())
    assert noise.net[-1].weight.grad.abs().sum() > 0


def test_noise_is_bounded_and_starts_at_sigma_init():
    noise = ChainNoise(
        STATE_DIM, 4, 2, mode="learned", sigma_init=0.1, sigma_min=0.02, sigma_max=0.3
    )
    x, s, t = torch.randn(8, 4, 2), torch.randn(8, STATE_DIM), torch.rand(8)
    torch.testing.assert_close(noise(s, x, t), torch.full((8, 4, 2), 0.1))
    with torch.no_grad():
        noise.net[-1].bias.fill_(50.0)
    assert torch.allclose(noise(s, x, t), torch.tensor(0.3))
    assert list(ChainNoise(STATE_DIM, 4, 2, mode="fixed").parameters()) == []


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"mode": "gaussian"}, "noise mode must be one of"),
        ({"sigma_init": 0.5, "sigma_max": 0.3}, "sigma_min <= sigma_init <= sigma_max"),
        ({"sigma_min": 0.0}, "0 < sigma_min"),
    ],
)
def test_bad_noise_settings_are_named(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ChainNoise(STATE_DIM, 4, 2, **kwargs)


def test_chain_shape_is_checked(toy_imitation):
    noise = ChainNoise(STATE_DIM, 4, 2)
    cond = toy_imitation.encode(_obs(2))
    with pytest.raises(ValueError, match=r"chain: expected \(B, 5, 4, 2\) for K=4"):
        chain_log_prob(toy_imitation, noise, cond, torch.zeros(2, 4, 4, 2))


def test_actor_writes_chain_chunk_and_executed_actions(toy_imitation):
    policy = toy_imitation
    actor = FlowNoiseActor(policy, ChainNoise(STATE_DIM, 4, 2))
    actor.set_seed(0)
    td = actor(_obs(3))
    chain = td.get(CHAIN_KEY)
    chunk = policy.action_normalizer.unnormalize(chain[:, -1])
    torch.testing.assert_close(td.get(ACTION_CHUNK_KEY), chunk)
    torch.testing.assert_close(td.get(EXEC_CHUNK_KEY), chunk[:, :2])
    torch.testing.assert_close(td.get(ACTION_KEY), chunk[:, 0])
    with torch.no_grad():
        dist = actor.get_dist(td)
        torch.testing.assert_close(dist.log_prob(chain), td.get(LOG_PROB_KEY))
    single = actor(_obs(1)[0])  # batch []: one decision
    assert single.get(CHAIN_KEY).shape == (5, 4, 2) and single.get(LOG_PROB_KEY).shape == ()
    with pytest.raises(ValueError, match=r"n_exec must be in \[1, H=4\]"):
        FlowNoiseActor(policy, ChainNoise(STATE_DIM, 4, 2), n_exec=5)


def test_cached_encoding_gives_the_same_log_prob(toy_imitation):
    from mopa_rl.rl import COND_KEY

    actor = FlowNoiseActor(toy_imitation, ChainNoise(STATE_DIM, 4, 2))
    td = actor(_obs(5))
    with torch.no_grad():
        plain = actor.get_dist(td).log_prob(td.get(CHAIN_KEY))
        actor.cache_encoding(td, chunk=2)  # in chunks of 2: the pieces are joined in order
        assert td.get(COND_KEY).batch_size == (5,)
        torch.testing.assert_close(actor.get_dist(td).log_prob(td.get(CHAIN_KEY)), plain)
