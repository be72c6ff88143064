"""The evaluation runner: which weights it loads (EMA by default), parallel workers (results in
the input order, the same as one process), and the error when a worker dies."""

from __future__ import annotations

import os
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from mopa_rl.analysis.sources import load_policy as load_for_analysis
from mopa_rl.eval.runner import (
    EpisodeSpec,
    PolicySpec,
    _load_actor,
    run_episodes,
    run_episodes_parallel,
)
from mopa_rl.models import MLPConfig, PolicyConfig, load_policy, make_policy
from mopa_rl.normalization import NormStats

PICK, PLACE = "MiniHAB-PickApple-v0", "MiniHAB-PlaceBowl-v0"


def _stats() -> dict[str, NormStats]:
    g = torch.Generator().manual_seed(3)
    return {
        "state": NormStats(torch.randn(42, generator=g), torch.rand(42, generator=g) + 0.5,
                           -torch.ones(42), torch.ones(42)),
        "action": NormStats(torch.zeros(11), torch.full((11,), 0.5), -torch.ones(11),
                            torch.ones(11)),
    }  # fmt: skip


def _state_mlp(seed: int) -> torch.nn.Module:
    torch.manual_seed(seed)
    cfg = PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=32, depth=2))
    return make_policy(cfg, norm_stats=_stats())


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A state-only policy directory with ``ema.safetensors`` as training writes it: the averaged
    weights plus ``n_averaged``. Here the EMA's output bias is shifted (every action moves by
    about +1), so the two weight sets act visibly differently."""
    path = tmp_path_factory.mktemp("ckpt")
    policy = _state_mlp(0)
    policy.save(path)
    ema = {k: v.clone() for k, v in policy.state_dict().items()}
    ema["field.4.bias"] += 2.0
    save_file({**ema, "n_averaged": torch.tensor(7)}, path / "ema.safetensors")
    return path


def _same_weights(module: torch.nn.Module, weights: dict[str, torch.Tensor]) -> bool:
    state = module.state_dict()
    return state.keys() == weights.keys() and all(torch.equal(state[k], weights[k]) for k in state)


def test_evaluation_loads_the_ema_weights_unless_told_not_to(checkpoint: Path) -> None:
    model = load_file(checkpoint / "model.safetensors")
    ema = {k: v for k, v in load_file(checkpoint / "ema.safetensors").items() if k != "n_averaged"}
    assert not _same_weights(_state_mlp(0), ema)  # the two files differ
    default = _load_actor(PolicySpec("checkpoint", str(checkpoint), noise_scale=0.5), "cpu")
    assert _same_weights(default, ema) and not default.training and default.noise_scale == 0.5
    raw = _load_actor(PolicySpec("checkpoint", str(checkpoint), ema=False), "cpu")
    assert _same_weights(raw, model)
    assert _load_actor(PolicySpec("demonstrator"), "cpu") is None
    # The analyses load through the same path (their ema= flag).
    assert _same_weights(load_for_analysis(str(checkpoint))[0], ema)
    assert _same_weights(load_for_analysis(str(checkpoint), ema=False)[0], model)


def test_policy_spec_kind_expert_is_the_demonstrators_old_name() -> None:
    with pytest.warns(DeprecationWarning, match='use PolicySpec\\("demonstrator"\\)'):
        spec = PolicySpec("expert")
    assert spec == PolicySpec("demonstrator")


def test_a_checkpoint_without_ema_loads_its_model_weights(checkpoint: Path, tmp_path: Path) -> None:
    _state_mlp(0).save(tmp_path)
    actor = _load_actor(PolicySpec("checkpoint", str(tmp_path)), "cpu")
    assert _same_weights(actor, load_file(checkpoint / "model.safetensors"))


class _DiesWhenUnpickled:
    """Stands for a worker crash (a segfault, the OOM killer): unpickling it in the worker ends
    that process at once, while it holds its task."""

    def __reduce__(self):
        return (os._exit, (3,))

    def __repr__(self) -> str:
        return "<dies>"


@pytest.mark.slow  # two spawned workers import the runner: ~15 s on 2 cores
def test_a_dead_worker_is_reported_with_its_skill_and_seeds() -> None:
    episodes = [EpisodeSpec(PICK, 0, _DiesWhenUnpickled()) for _ in range(2)]  # one per worker
    with pytest.raises(RuntimeError) as info:
        run_episodes_parallel(episodes, PolicySpec("demonstrator"), workers=2)
    assert str(info.value).startswith(
        f"an evaluation worker died while running {PICK} seeds [<dies>]: "
    )
    assert "terminated abruptly" in str(info.value)  # the pool's own account, kept


def _key(r) -> tuple:
    return (r.skill, r.run, r.seed, r.success, r.steps, round(r.ret, 4))


@pytest.mark.sim
@pytest.mark.slow
def test_two_workers_give_one_process_results_in_the_input_order(checkpoint: Path) -> None:
    # Interleaved skills and runs: two skills, each split over both workers (four tasks).
    episodes = [
        EpisodeSpec(PICK, 0, 11),
        EpisodeSpec(PLACE, 0, 11),
        EpisodeSpec(PICK, 0, 12),
        EpisodeSpec(PLACE, 1, 13),
        EpisodeSpec(PICK, 1, 13),
    ]
    seen: list = []
    spec = PolicySpec("checkpoint", str(checkpoint), n_exec=2)
    parallel = run_episodes_parallel(episodes, spec, workers=2, max_steps=6, on_result=seen.append)
    assert [(r.skill, r.run, r.seed) for r in parallel] == [
        (e.skill, e.run, e.seed) for e in episodes
    ]
    assert sorted(map(_key, seen)) == sorted(map(_key, parallel))  # each reported once

    # The expectation: this process, the EMA weights loaded by hand.
    ema_policy = load_policy(checkpoint)
    ema = load_file(checkpoint / "ema.safetensors")
    ema_policy.load_state_dict({k: v for k, v in ema.items() if k != "n_averaged"})
    expected = run_episodes(episodes, ema_policy.eval(), max_steps=6, n_exec=2)
    assert [_key(r) for r in parallel] == [_key(r) for r in expected]

    # ema=false acts with model.safetensors: other returns on the same seeds.
    raw = run_episodes_parallel(episodes[:2], PolicySpec("checkpoint", str(checkpoint), ema=False,
                                n_exec=2), workers=1, max_steps=6)  # fmt: skip
    by_hand = run_episodes(episodes[:2], load_policy(checkpoint).eval(), max_steps=6, n_exec=2)
    assert [_key(r) for r in raw] == [_key(r) for r in by_hand]
    assert all(abs(a.ret - b.ret) > 1e-3 for a, b in zip(raw, parallel, strict=False)), (
        raw,
        parallel,
    )
