"""Chunk execution through TorchRL's MultiStepActorWrapper: n_exec = 2 of H = 4, then replan."""

from __future__ import annotations

import pytest
import torch

from mopa_rl.models import make_chunk_executor


def _step_flags(td, *flags: bool) -> None:
    td.set("is_init", torch.tensor(flags, dtype=torch.bool)[:, None])


def test_runs_two_actions_then_replans(policy, batch_factory) -> None:
    calls = []
    policy.register_forward_hook(lambda mod, args, out: calls.append(args[0].batch_size[0]))
    executor = make_chunk_executor(policy)
    td = batch_factory(2, chunk=False)
    _step_flags(td, True, True)
    actions, chunks = [], []
    with torch.no_grad():
        for _ in range(5):
            td = executor(td)
            actions.append(td.get("action").clone())
            chunks.append(td.get(("vla_action", "chunk")).clone())
            _step_flags(td, False, False)
    assert calls == [2, 2, 2]  # steps 0, 2, 4
    assert torch.equal(actions[0], chunks[0][:, 0]) and torch.equal(actions[1], chunks[0][:, 1])
    assert torch.equal(chunks[1], chunks[0]) and not torch.equal(chunks[2], chunks[0])
    assert torch.equal(actions[2], chunks[2][:, 0]) and torch.equal(actions[3], chunks[2][:, 1])


def test_a_reset_env_replans_alone(policy, batch_factory) -> None:
    calls = []
    policy.register_forward_hook(lambda mod, args, out: calls.append(args[0].batch_size[0]))
    executor = make_chunk_executor(policy)
    td = batch_factory(2, chunk=False)
    _step_flags(td, True, True)
    with torch.no_grad():
        td = executor(td)
        first = td.get(("vla_action", "chunk")).clone()
        _step_flags(td, False, True)  # env 1 was reset
        td = executor(td)
    assert calls == [2, 1]
    chunk = td.get(("vla_action", "chunk"))
    assert torch.equal(chunk[0], first[0]) and not torch.equal(chunk[1], first[1])
    assert torch.equal(td.get("action")[0], first[0, 1]) and torch.equal(
        td.get("action")[1], chunk[1, 0]
    )


def test_bad_n_exec(policy) -> None:
    with pytest.raises(ValueError, match=r"n_exec must be in \[1, H=4\]"):
        make_chunk_executor(policy, n_exec=5)
