"""The TensorDict policy: outputs, input errors, seeded sampling, the Euler loop, call counts."""

from __future__ import annotations

import pytest
import torch

from mopa_rl.models import make_policy
from mopa_rl.models.euler import euler_sample
from mopa_rl.normalization import NormStats


def test_forward_writes_chunk_and_first_action(policy, batch_factory) -> None:
    td = batch_factory(3, chunk=False)
    out = policy(td)
    chunk = out.get(("vla_action", "chunk"))
    assert chunk.shape == (3, 4, 11) and chunk.dtype == torch.float32
    assert torch.equal(out.get("action"), chunk[:, 0])
    assert set(policy.out_keys) == {("vla_action", "chunk"), "action"}
    assert ("observation", "image", "fetch_head") in policy.in_keys


def test_encode_returns_query_states(policy, batch_factory) -> None:
    cond = policy.encode(batch_factory(2))
    assert cond["manip_query_states"].shape == (2, 8, 64)
    assert cond["mobile_query_states"].shape == (2, 8, 64)
    assert "query_pad_mask" not in cond


def test_unbatched_tensordict(policy, batch_factory) -> None:
    td = batch_factory(1, chunk=False)[0]
    out = policy(td)
    assert out.get(("vla_action", "chunk")).shape == (4, 11) and out.get("action").shape == (11,)


@pytest.mark.parametrize(
    ("edit", "error", "message"),
    [
        (
            lambda td: td.set(
                ("observation", "image", "fetch_hand"),
                td["observation", "image", "fetch_hand"][..., :32, :],
            ),
            ValueError,
            r"\('observation', 'image', 'fetch_hand'\): expected uint8 \(B, 3, 64, 64\)",
        ),
        (
            lambda td: td.set(
                ("observation", "image", "fetch_head"),
                td["observation", "image", "fetch_head"].float(),
            ),
            ValueError,
            "expected uint8",
        ),
        (
            lambda td: td.del_(("observation", "image", "fetch_hand")),
            KeyError,
            r"missing camera image .*fetch_hand.*has images for \['fetch_head'\]",
        ),
        (
            lambda td: td.set(("observation", "state"), torch.zeros(td.shape[0], 40)),
            ValueError,
            r"\('observation', 'state'\): expected \(B, 42\), got \(3, 40\)",
        ),
        (lambda td: td.del_("language_instruction"), KeyError, "language_instruction"),
    ],
)
def test_bad_inputs_raise_clear_errors(policy, batch_factory, edit, error, message) -> None:
    td = batch_factory(3, chunk=False)
    edit(td)
    with pytest.raises(error, match=message):
        policy(td)


def test_norm_stats_of_wrong_size_are_refused(config_factory) -> None:
    with pytest.raises(ValueError, match=r"norm_stats\['state'\] has dim 10, expected 42"):
        make_policy(config_factory(), norm_stats={"state": NormStats.identity(10)})


def test_seeded_sampling_is_reproducible(policy, batch_factory) -> None:
    td = batch_factory(2, chunk=False)
    with torch.no_grad():
        a = policy.sample_chunk(td, torch.Generator().manual_seed(3))
        b = policy.sample_chunk(td, torch.Generator().manual_seed(3))
        c = policy.sample_chunk(td, torch.Generator().manual_seed(4))
        policy.set_seed(3)
        d = policy.sample_chunk(td)
    assert torch.equal(a, b) and torch.equal(a, d) and not torch.allclose(a, c)


def _stats(dim: int, seed: int) -> NormStats:
    g = torch.Generator().manual_seed(seed)
    mean, std = torch.randn(dim, generator=g), torch.rand(dim, generator=g) + 0.5
    return NormStats(mean, std, mean - 2 * std, mean + 2 * std)


def test_sampler_matches_a_hand_written_euler_loop(config_factory, batch_factory) -> None:
    torch.manual_seed(0)
    stats = {"state": _stats(42, 1), "action": _stats(11, 2)}
    policy = make_policy(config_factory(), norm_stats=stats)
    td = batch_factory(2, chunk=False)
    with torch.no_grad():
        got = policy.sample_chunk(td, torch.Generator().manual_seed(7))
        # by hand: noise drawn man then mob, N = 4 steps of 1/4 at tau = 0, 1/4, 2/4, 3/4
        g = torch.Generator().manual_seed(7)
        a_man, a_mob = torch.randn(2, 4, 8, generator=g), torch.randn(2, 4, 3, generator=g)
        cond = policy.encode(td)
        state = (td["observation", "state"] - stats["state"].mean) / stats["state"].std
        torch.testing.assert_close(cond["state"], state)
        for n in range(4):
            tau = torch.full((2,), n / 4)
            u_man, u_mob = policy.action_head(
                cond["manip_query_states"], cond["mobile_query_states"], state, a_man, a_mob, tau
            )
            a_man, a_mob = a_man + u_man / 4, a_mob + u_mob / 4
        expected = torch.cat([a_man, a_mob], -1) * stats["action"].std + stats["action"].mean
    torch.testing.assert_close(got, expected, rtol=1e-6, atol=1e-6)


def test_chunk_costs_one_backbone_pass_and_n_decoder_passes(policy, batch_factory) -> None:
    calls = {"backbone": 0, "decoder": 0}
    query_inputs = []
    policy.perception.backbone.register_forward_hook(
        lambda *a: calls.__setitem__("backbone", calls["backbone"] + 1)
    )

    def on_decoder(mod, args):
        calls["decoder"] += 1
        query_inputs.append(args[0].clone())

    policy.action_head.decoder.register_forward_pre_hook(on_decoder)
    with torch.no_grad():
        policy.sample_chunk(batch_factory(2, chunk=False))
    assert calls == {"backbone": 1, "decoder": 4}
    # every evaluation starts the query stream afresh from Phi(H^q), never from a previous one
    assert all(torch.equal(q, query_inputs[0]) for q in query_inputs)


def test_euler_convention_noise_at_zero_data_at_one() -> None:
    torch.manual_seed(0)
    target_man, target_mob = torch.randn(2, 4, 8), torch.randn(2, 4, 3)

    def exact_field(a_man, a_mob, tau):  # the conditional field towards a data point
        t = tau[:, None, None]
        return (target_man - a_man) / (1 - t), (target_mob - a_mob) / (1 - t)

    man, mob = euler_sample(exact_field, torch.randn(2, 4, 8), torch.randn(2, 4, 3), 4)
    torch.testing.assert_close(man, target_man)
    torch.testing.assert_close(mob, target_mob)


def test_euler_uses_the_pre_update_pair_for_both_branches() -> None:
    torch.manual_seed(0)

    def crossed(a_man, a_mob, tau):  # each branch's velocity depends on the other branch
        return a_mob[..., :1].expand(-1, -1, 2) + tau[:, None, None], -a_man[..., :1]

    man0, mob0 = torch.randn(1, 4, 2), torch.randn(1, 4, 1)
    man, mob = euler_sample(crossed, man0, mob0, 3)
    m, b = man0, mob0
    for n in range(3):
        old_m, old_b = m, b
        m = old_m + (old_b.expand(-1, -1, 2) + n / 3) / 3
        b = old_b - old_m[..., :1] / 3
    torch.testing.assert_close(man, m)
    torch.testing.assert_close(mob, b)


def test_generator_on_another_device_is_refused(policy) -> None:
    policy.set_seed(0)
    assert policy.generator.device == policy.device
    # pretend the policy moved after seeding (its device is read from the normalizer)
    policy.action_normalizer.shift = policy.action_normalizer.shift.to("meta")
    with pytest.raises(ValueError, match="noise generator is on cpu but the policy is on meta"):
        policy.sample_noise(1)


def test_bfloat16_networks_keep_float32_statistics_and_outputs(
    config_factory, batch_factory
) -> None:
    from mopa_rl.objectives.flow_matching import CoupledFlowMatchingLoss

    cfg = config_factory()
    cfg.backbone.dtype = "bfloat16"
    torch.manual_seed(0)
    policy = make_policy(cfg)
    assert {p.dtype for p in policy.parameters()} == {torch.bfloat16}
    assert policy.action_normalizer.shift.dtype == torch.float32  # statistics are not rounded
    loss = CoupledFlowMatchingLoss(policy)(batch_factory(2))["loss"]
    loss.backward()
    assert torch.isfinite(loss) and loss.dtype == torch.float32
    with torch.no_grad():
        assert policy.sample_chunk(batch_factory(2, chunk=False)).dtype == torch.float32


def test_mlp_state_encoder_is_an_option(config_factory, batch_factory) -> None:
    from mopa_rl.models import DecoderConfig

    torch.manual_seed(0)
    policy = make_policy(config_factory(decoder=DecoderConfig(state_encoder="mlp")))
    names = [n for n, _ in policy.named_parameters() if n.startswith("action_head.state_enc.man")]
    assert names == [
        f"action_head.state_enc.man.{i}.{p}" for i in (0, 2) for p in ("weight", "bias")
    ]
    td = batch_factory(2, chunk=False)
    with torch.no_grad():
        a = policy.sample_chunk(td, torch.Generator().manual_seed(0))
        td["observation", "state"] += 1.0
        b = policy.sample_chunk(td, torch.Generator().manual_seed(0))
    assert a.shape == (2, 4, 11) and not torch.allclose(a, b)  # the state reaches the actions
    with pytest.raises(ValueError, match="state_encoder must be"):
        DecoderConfig(state_encoder="cnn")
