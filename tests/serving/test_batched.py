"""Batched inference: per-request noise makes a served episode replay the in-process one whatever
the batch it landed in (bit for bit in batches of one, up to float rounding in larger ones), and
errors reach the worker that caused them."""

from __future__ import annotations

import threading

import pytest
import torch

from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_KEY, STATE_KEY
from mopa_rl.models import make_chunk_executor
from mopa_rl.serving import (
    NOISE_MAN_KEY,
    NOISE_MOB_KEY,
    NoiseConditionedPolicy,
    NoiseShape,
    NoiseSource,
    ServerOptions,
    serve_policy,
)


def test_the_noise_source_draws_what_the_policy_draws_for_the_same_seed(policy) -> None:
    source = NoiseSource(NoiseShape.of(policy), seed=7)
    policy.set_seed(7)
    for batch in (1, 3):  # successive draws stay in step too
        ours, theirs = source.draw(batch), policy.sample_noise(batch)
        assert all(torch.equal(a, b) for a, b in zip(ours, theirs, strict=True))
        assert ours[0].shape == (batch, 4, 8) and ours[1].shape == (batch, 4, 3)


def _with_noise(td, seeds: list[int], shape: NoiseShape):
    draws = [NoiseSource(shape, s).draw(1) for s in seeds]
    td.set(NOISE_MAN_KEY, torch.cat([m for m, _ in draws]))
    td.set(NOISE_MOB_KEY, torch.cat([m for _, m in draws]))
    return td


def _same(a: torch.Tensor, b: torch.Tensor, exact: bool) -> bool:
    """Equal bit for bit, or (batched kernels round differently) within 1e-5."""
    return torch.equal(a, b) if exact else bool(torch.allclose(a, b, rtol=0, atol=1e-5))


def test_each_row_integrates_from_its_own_noise_whatever_shares_its_batch(policy, obs) -> None:
    """Three rows with three instructions of different lengths (MoPA pads prompts), batched in
    either order: each row's chunk is the policy's own call on that row alone with the row's seed,
    to float rounding; a batch of one is bit-identical."""
    shape, seeds, rows = NoiseShape.of(policy), [10, 11, 12], obs(3, seed=1)
    with torch.no_grad():
        alone = []
        for i, s in enumerate(seeds):
            policy.set_seed(s)
            alone.append(policy(rows[i : i + 1].clone())[ACTION_CHUNK_KEY][0])
        served = NoiseConditionedPolicy(policy)
        out = served(_with_noise(rows.clone(), seeds, shape))[ACTION_CHUNK_KEY]
        order = [2, 0, 1]
        flipped = served(_with_noise(rows[order].clone(), [seeds[i] for i in order], shape))
        single = served(_with_noise(rows[1:2].clone(), seeds[1:2], shape))
    for i in range(3):
        assert _same(out[i], alone[i], exact=False)
        assert _same(flipped[ACTION_CHUNK_KEY][order.index(i)], alone[i], exact=False)
    assert torch.equal(single[ACTION_CHUNK_KEY][0], alone[1])
    assert torch.equal(single[ACTION_KEY], single[ACTION_CHUNK_KEY][:, 0])
    assert not torch.allclose(out[0], out[1])  # the seeds matter


def test_rows_without_noise_of_the_right_shape_are_refused(policy, obs) -> None:
    td = obs(2, seed=0)
    td.set(NOISE_MAN_KEY, torch.zeros(2, 4, 8))
    td.set(NOISE_MOB_KEY, torch.zeros(2, 4, 2))
    with pytest.raises(
        ValueError, match=r"\('flow_noise', 'mob'\): expected float noise of shape \(2, 4, 3\)"
    ):
        NoiseConditionedPolicy(policy)(td)


def _episode(observation, actor, seed: int, steps: int = 6) -> list[torch.Tensor]:
    """A chunk-executed episode on synthetic observations: the actions taken, one per step."""
    executor = make_chunk_executor(actor, n_exec=2)
    actor.set_seed(seed)
    td = observation(1, seed=seed)
    actions = []
    for t in range(steps):
        td.update(observation(1, seed=100 * seed + t), inplace=False)
        td.set("is_init", torch.tensor([[t == 0]]))
        td = executor(td)
        actions.append(td[ACTION_KEY].clone())
    return actions


@pytest.mark.parametrize("max_batch", [1, 3])
def test_served_episodes_replay_the_in_process_ones(policy, obs, max_batch: int) -> None:
    """Three workers (threads here), each its own episode seed, served together: batches of one
    replay the in-process actions bit for bit, batches of three to float rounding."""
    seeds = [3, 4, 5]
    with torch.no_grad():
        expected = {s: _episode(obs, policy, s) for s in seeds}
    # min_batch_size=max_batch: the server waits for the workers, so the passes are batched.
    options = ServerOptions(max_batch, min_batch_size=max_batch, timeout=1.0, device="cpu")
    got: dict[int, list[torch.Tensor]] = {}
    with serve_policy(policy, clients=3, options=options) as service:
        threads = [
            threading.Thread(target=lambda h=h, s=s: got.__setitem__(s, _episode(obs, h, s)))
            for h, s in zip(service.handles, seeds, strict=True)
        ]
        for th in threads:
            th.start()
        for th in threads:
            th.join(timeout=120)
        stats = service.stats()
    assert stats["avg_batch_size"] == 1.0 if max_batch == 1 else stats["avg_batch_size"] > 1.5
    for s in seeds:
        assert len(got[s]) == len(expected[s]) == 6
        assert all(_same(a, b, max_batch == 1) for a, b in zip(got[s], expected[s], strict=True)), s


def test_a_bad_request_fails_its_caller_and_the_server_serves_on(policy, obs) -> None:
    with serve_policy(policy, clients=1, options=ServerOptions(device="cpu")) as service:
        (handle,) = service.handles
        bad = obs(1, seed=0)
        bad.set(STATE_KEY, torch.zeros(1, 41))
        with pytest.raises(
            ValueError, match=r"\('observation', 'state'\): expected \(B, 42\), got \(1, 41\)"
        ):
            handle(bad)
        handle.set_seed(0)
        assert handle(obs(1, seed=0))[ACTION_CHUNK_KEY].shape == (1, 4, 11)
