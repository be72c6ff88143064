"""Evaluation through the inference server (one policy copy serving the workers) gives the
per-worker-copy results: the same episodes, returns and steps, in the input order."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from mopa_rl.eval.runner import EpisodeSpec, PolicySpec, run_episodes, run_episodes_parallel
from mopa_rl.models import MLPConfig, PolicyConfig, load_policy, make_policy
from mopa_rl.serving import ServerOptions

PICK, PLACE = "MiniHAB-PickApple-v0", "MiniHAB-PlaceBowl-v0"
EPISODES = [EpisodeSpec(PICK, 0, 11), EpisodeSpec(PLACE, 0, 11), EpisodeSpec(PICK, 0, 12)]


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A state-only policy: sampling noise moves its actions, so seeding per episode matters."""
    path = tmp_path_factory.mktemp("ckpt")
    torch.manual_seed(0)
    make_policy(PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=32, depth=2))).save(path)
    return path


def _key(r) -> tuple:
    return (r.skill, r.run, r.seed, r.success, r.steps, r.ret)


@pytest.mark.sim
def test_one_served_worker_replays_the_in_process_episodes_exactly(checkpoint: Path) -> None:
    spec = PolicySpec("checkpoint", str(checkpoint), n_exec=2)
    served = run_episodes_parallel(
        EPISODES, spec, workers=1, max_steps=6, server=ServerOptions(device="cpu")
    )
    expected = run_episodes(EPISODES, load_policy(checkpoint).eval(), max_steps=6, n_exec=2)
    assert [_key(r) for r in served] == [_key(r) for r in expected]  # returns to the last bit


@pytest.mark.sim
@pytest.mark.slow  # two spawned workers import the runner: ~15 s on 2 cores
def test_two_workers_on_one_served_copy_give_the_per_worker_results(checkpoint: Path) -> None:
    spec = PolicySpec("checkpoint", str(checkpoint), n_exec=2)
    options = ServerOptions(max_batch_size=2, device="cpu")
    served = run_episodes_parallel(EPISODES, spec, workers=2, max_steps=6, server=options)
    expected = run_episodes(EPISODES, load_policy(checkpoint).eval(), max_steps=6, n_exec=2)
    assert [(r.skill, r.run, r.seed) for r in served] == [
        (e.skill, e.run, e.seed) for e in EPISODES
    ]
    for got, want in zip(served, expected, strict=True):  # batched rows: float rounding at most
        assert _key(got)[:5] == _key(want)[:5]
        assert got.ret == pytest.approx(want.ret, abs=1e-4)
