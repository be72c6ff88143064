"""Rollout collection with TorchRL collectors: complete labelled episodes, weight sync to worker
processes, and a worker failure that surfaces as an error (never a hang)."""

from __future__ import annotations

import signal

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from mopa_rl.keys import STATE_KEY
from mopa_rl.online.collection import make_collector, split_trajectories
from mopa_rl.online.mixture import BY_EXPERT_KEY, EXPERT_ACTION_KEY, MixturePolicy
from mopa_rl.splits import ONLINE_SEEDS

pytestmark = [pytest.mark.sim, pytest.mark.slow]
SKILL = "MiniHAB-PickApple-v0"


def _linear_learner(bias: float) -> TensorDictModule:
    """A state -> action learner whose output is exactly ``bias`` (weights zero)."""
    net = torch.nn.Linear(42, 11)
    torch.nn.init.zeros_(net.weight)
    torch.nn.init.constant_(net.bias, bias)
    return TensorDictModule(net, [STATE_KEY], ["action"])


class _Deadline:
    """Fails the test instead of hanging if collection blocks."""

    def __init__(self, seconds: int) -> None:
        self.seconds = seconds

    def __enter__(self) -> None:
        def fail(*_: object) -> None:
            raise TimeoutError(f"collection blocked for {self.seconds} s")

        signal.signal(signal.SIGALRM, fail)
        signal.alarm(self.seconds)

    def __exit__(self, *exc: object) -> None:
        signal.alarm(0)


def test_sync_collector_pushes_learner_weights_to_the_workers() -> None:
    policy = MixturePolicy(_linear_learner(0.1), beta=0.0, seed=0)
    collector = make_collector(
        [SKILL], policy, episodes=2, workers_per_skill=2, obs_mode="state", max_steps=12, seed=3
    )
    try:
        with _Deadline(300):
            batches = iter(collector)
            first = split_trajectories(next(batches))
            assert len(first) >= 2 and all(t.length == 12 for t in first)
            for t in first:
                assert ONLINE_SEEDS.start <= t.seed < ONLINE_SEEDS.stop
                assert t.instruction == "pick up the apple from the counter"
                assert torch.allclose(t.data["action"], torch.full((12, 11), 0.1))
                assert not t.data[BY_EXPERT_KEY].any()
                labels = t.data[EXPERT_ACTION_KEY]
                assert labels.shape == (12, 11) and labels.abs().max() <= 1
                assert not torch.allclose(labels, t.data["action"])
            # The learner changes on this side; workers must act with the new weights.
            torch.nn.init.constant_(policy.learner.module.bias, -0.2)
            collector.update_policy_weights_(TensorDict.from_module(policy))
            new = torch.full((12, 11), -0.2)
            later = []
            # Episodes in flight at the update finish with the new weights; later ones are new.
            while not any(torch.allclose(t.data["action"], new) for t in later):
                assert len(later) < 12, "workers never acted with the pushed weights"
                later.extend(split_trajectories(next(batches)))
    finally:
        collector.shutdown()


def test_a_failing_worker_raises_instead_of_hanging() -> None:
    # NaN actions: the env refuses them inside the worker process (ManiSkillEnv validation).
    policy = MixturePolicy(_linear_learner(float("nan")), beta=0.0)
    collector = make_collector([SKILL], policy, episodes=1, obs_mode="state", max_steps=10)
    try:
        with _Deadline(240), pytest.raises(RuntimeError, match="process failed"):
            next(iter(collector))
    finally:
        collector.shutdown()


def test_ray_collector_with_two_local_workers_syncs_weights() -> None:
    pytest.importorskip("ray")
    policy = MixturePolicy(_linear_learner(0.1), beta=0.0, seed=0)
    collector = make_collector(
        [SKILL], policy, episodes=2, workers_per_skill=2, obs_mode="state", max_steps=12, kind="ray"
    )
    try:
        with _Deadline(300):
            batches = iter(collector)
            first = split_trajectories(next(batches))
            assert len(first) == 2 and len({t.seed for t in first}) == 2  # one per Ray actor
            for t in first:
                assert t.length == 12 and torch.allclose(
                    t.data["action"], torch.full((12, 11), 0.1)
                )
                assert t.data[EXPERT_ACTION_KEY].shape == (12, 11)
            torch.nn.init.constant_(policy.learner.module.bias, -0.2)
            collector.update_policy_weights_(TensorDict.from_module(policy))
            new = torch.full((12, 11), -0.2)
            later = []
            while not any(torch.allclose(t.data["action"], new) for t in later):
                assert len(later) < 12, "Ray actors never acted with the pushed weights"
                later.extend(split_trajectories(next(batches)))
    finally:
        collector.shutdown()
