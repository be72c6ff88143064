"""The DAgger mixture policy: who acts, seeded coin flips, beta validation, switching mid-episode."""

from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule
from torchrl.modules.tensordict_module.actors import MultiStepActorWrapper

from mopa_rl.online.mixture import BY_DEMONSTRATOR_KEY, DEMONSTRATOR_ACTION_KEY, MixturePolicy


class _Counting(torch.nn.Module):
    """Writes a constant action and counts its calls."""

    def __init__(self, value: float) -> None:
        super().__init__()
        self.value, self.calls = value, 0

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        self.calls += 1
        return torch.full((*state.shape[:-1], 11), self.value)


def _td(batch: int = 256) -> TensorDict:
    return TensorDict(
        {"state": torch.zeros(batch, 3), DEMONSTRATOR_ACTION_KEY: torch.full((batch, 11), -0.5)},
        batch_size=[batch],
    )


def test_beta_one_uses_the_demonstrator_without_calling_the_learner() -> None:
    net = _Counting(0.25)
    policy = MixturePolicy(TensorDictModule(net, ["state"], ["action"]), beta=1.0)
    out = policy(_td())
    assert torch.equal(out["action"], torch.full((256, 11), -0.5))
    assert out[BY_DEMONSTRATOR_KEY].all() and net.calls == 0


def test_mixing_follows_beta_and_is_seeded() -> None:
    def run(seed: int) -> torch.Tensor:
        policy = MixturePolicy(TensorDictModule(_Counting(0.25), ["state"], ["action"]), 0.3, seed)
        return policy(_td(4000))[BY_DEMONSTRATOR_KEY]

    flags = run(1)
    assert abs(flags.float().mean().item() - 0.3) < 0.03
    assert torch.equal(flags, run(1)) and not torch.equal(flags, run(2))
    policy = MixturePolicy(TensorDictModule(_Counting(0.25), ["state"], ["action"]), 0.0)
    out = policy(_td())
    assert (
        torch.equal(out["action"], torch.full((256, 11), 0.25))
        and not out[BY_DEMONSTRATOR_KEY].any()
    )
    with pytest.raises(ValueError, match=r"beta must be in \[0, 1\]"):
        policy.set_beta(1.5)
    with pytest.raises(KeyError, match="DemonstratorLabel"):
        policy(TensorDict({"state": torch.zeros(2, 3)}, batch_size=[2]))


def test_a_chunk_executor_can_take_over_mid_episode() -> None:
    """beta 1 -> 0.5 between steps: the executor has no plan yet and must plan, not fail."""

    class Chunk(torch.nn.Module):
        def forward(self, state: torch.Tensor) -> torch.Tensor:
            return torch.zeros(*state.shape[:-1], 4, 11)

    actor = TensorDictModule(Chunk(), ["state"], [("vla_action", "chunk")])
    executor = MultiStepActorWrapper(
        actor,
        n_steps=4,
        replan_interval=2,
        action_keys=["action"],
        chunk_keys=[("vla_action", "chunk")],
    )
    policy = MixturePolicy(executor, beta=1.0)
    td = _td(8).set("is_init", torch.ones(8, 1, dtype=torch.bool))
    td = policy(td)
    td.set("is_init", torch.zeros(8, 1, dtype=torch.bool))  # a later step of the same episodes
    policy.set_beta(0.5)
    out = policy(td)
    learner = ~out[BY_DEMONSTRATOR_KEY].squeeze(-1)
    assert learner.any() and torch.equal(
        out["action"][learner], torch.zeros(int(learner.sum()), 11)
    )


def test_every_frame_has_the_same_keys_whoever_acted() -> None:
    """A collector joins an episode's frames from several batches, so frames at beta = 1 (the
    learner idle) must carry the chunk executor's keys too: the real ChunkExecutor, as DAgger
    builds it, over beta 1 -> 0.5 -> 1 in one episode."""
    from mopa_rl.keys import OBSERVE_NEXT_KEY
    from mopa_rl.models.chunking import ChunkExecutor
    from mopa_rl.online.mixture import idle_executor_state

    calls = []

    class Chunk(torch.nn.Module):
        def forward(self, state: torch.Tensor) -> torch.Tensor:
            calls.append(state.shape[0])
            return torch.arange(4.0).view(1, 4, 1).expand(state.shape[0], 4, 11).clone()

    executor = ChunkExecutor(
        TensorDictModule(Chunk(), ["state"], [("vla_action", "chunk")]),
        n_steps=4,
        replan_interval=2,
        action_keys=["action"],
        chunk_keys=[("vla_action", "chunk")],
    )
    policy = MixturePolicy(executor, beta=1.0, seed=3)
    keys, actions = [], []
    td = _td(6).set("is_init", torch.ones(6, 1, dtype=torch.bool))
    for beta in [1.0, 1.0, 0.0, 0.0, 0.0, 1.0, 0.0]:
        policy.set_beta(beta)
        td = policy(td.clone())
        keys.append(set(td.keys(include_nested=True, leaves_only=True)))
        actions.append(td["action"][0, 0].item())
        td.set("is_init", torch.zeros(6, 1, dtype=torch.bool))
    assert all(k == keys[0] for k in keys), [k ^ keys[0] for k in keys]
    assert OBSERVE_NEXT_KEY in keys[0] and ("vla_action", "chunk") in keys[0]
    # beta 1, 1: the demonstrator; then the learner plans from the current state (chunk step 0),
    # executes 2 of 4, replans; after the demonstrator's step at beta 1 it plans afresh.
    assert actions == [-0.5, -0.5, 0.0, 1.0, 0.0, -0.5, 0.0]
    assert calls == [6, 6, 6]
    idle = idle_executor_state(executor, torch.zeros(2, 11))
    assert idle["counter"].dtype == torch.int32 and idle["counter"].eq(2).all()
    assert idle[("vla_action", "chunk")].shape == (2, 4, 11) and idle[OBSERVE_NEXT_KEY].all()
