"""Rollout collection with TorchRL collectors: complete labelled episodes, weight sync to worker
processes, Pick, Place and Open skills in one collector (workers cycling through several), the
dealing of env slots to workers, and a worker failure that surfaces as an error (never a hang)."""

from __future__ import annotations

import signal

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from mopa_rl.keys import STATE_KEY
from mopa_rl.online import collection
from mopa_rl.online.collection import make_collector, split_trajectories, worker_factories
from mopa_rl.online.mixture import BY_DEMONSTRATOR_KEY, DEMONSTRATOR_ACTION_KEY, MixturePolicy
from mopa_rl.splits import ONLINE_SEEDS

SKILL = "MiniHAB-PickApple-v0"
MIXED = ("MiniHAB-PickApple-v0", "MiniHAB-PlaceBowl-v0", "MiniHAB-OpenDrawer-v0")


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


def test_slots_are_dealt_round_robin_and_the_default_fits_the_cores(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    from mopa_rl.envs.minihab import SUITES

    suite = SUITES["MiniHAB-SetTable"]
    monkeypatch.setattr(collection, "usable_cpus", lambda: 2)
    workers = worker_factories(suite, seed=10)
    assert [[s.skill for s in w.slots] for w in workers] == [list(suite[0::2]), list(suite[1::2])]
    seeds = [s.seed for w in workers for s in w.slots]
    assert sorted(seeds) == list(
        range(10, 17)
    )  # each slot its own seed, as one worker per slot had
    info_keys = {s.info_keys for w in workers for s in w.slots}
    assert len(info_keys) == 1 and len(next(iter(info_keys))) == 13  # the suite's union, everywhere
    monkeypatch.setattr(collection, "usable_cpus", lambda: 16)
    assert len(worker_factories(suite)) == 7  # never more workers than slots
    assert len(worker_factories(suite, workers_per_skill=2)) == 14
    assert [len(w.slots) for w in worker_factories(suite, workers=3)] == [3, 2, 2]
    (single,) = worker_factories(suite, single=True)
    assert len(single.slots) == 7
    with pytest.raises(ValueError, match=r"workers must be in \[1, 7\]"):
        worker_factories(suite, workers=8)
    with pytest.raises(ValueError, match="kind='single' runs one worker"):
        worker_factories(suite, workers=2, single=True)


@pytest.mark.sim
@pytest.mark.slow
def test_pick_place_and_open_skills_share_one_collector_with_cycling_workers() -> None:
    from mopa_rl.envs.minihab import SKILLS
    from mopa_rl.online.rollouts import skill_of

    # beta = 1: the demonstrator acts, so every skill's episodes run to the time limit or succeed.
    policy = MixturePolicy(_linear_learner(0.0), beta=1.0, seed=0)
    # frames_per_batch=6 < max_steps: every batch after the first holds the frames of skills
    # other than those its positions had in the first one (a preallocated output buffer kept
    # the first batch's instruction strings there, so one skill's episodes were never seen).
    collector = make_collector(
        MIXED,
        policy,
        episodes=3,
        workers=2,
        obs_mode="state",
        max_steps=8,
        seed=5,
        frames_per_batch=6,
    )  # worker 0 cycles PickApple and OpenDrawer, worker 1 plays PlaceBowl
    try:
        with _Deadline(300):
            batches, by_skill = iter(collector), {s: [] for s in MIXED}
            while min(len(v) for v in by_skill.values()) < 2:
                for t in split_trajectories(next(batches)):
                    by_skill[skill_of(t.instruction, MIXED)].append(t)
    finally:
        collector.shutdown()
    for skill, trajs in by_skill.items():
        for t in trajs:
            assert t.length == 8 or t.success, (skill, t.length)
            assert t.data["next", "done"][-1].all() and not t.data["next", "done"][:-1].any()
            assert t.data[DEMONSTRATOR_ACTION_KEY].shape == (t.length, 11)
            assert t.instruction == SKILLS[skill].instruction
            frames = t.data.get("language_instruction")  # a NonTensorStack, one per frame
            assert frames.tolist() == [t.instruction] * t.length
            info = t.data["next", "info"]
            # The suite's key set everywhere; what a skill does not check holds the filler.
            assert not (info["obj_at_goal"].any() and skill != "MiniHAB-PlaceBowl-v0")
            measured = ~info["articulation_fraction"].isnan()
            assert measured.all() if skill == "MiniHAB-OpenDrawer-v0" else not measured.any()
        assert len({t.seed for t in trajs}) == len(trajs)  # new episodes, not replays


@pytest.mark.sim
@pytest.mark.slow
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
                assert not t.data[BY_DEMONSTRATOR_KEY].any()
                labels = t.data[DEMONSTRATOR_ACTION_KEY]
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


@pytest.mark.sim
@pytest.mark.slow
def test_a_failing_worker_raises_instead_of_hanging() -> None:
    # NaN actions: the env refuses them inside the worker process (ManiSkillEnv validation).
    policy = MixturePolicy(_linear_learner(float("nan")), beta=0.0)
    collector = make_collector([SKILL], policy, episodes=1, obs_mode="state", max_steps=10)
    try:
        with _Deadline(240), pytest.raises(RuntimeError, match="process failed"):
            next(iter(collector))
    finally:
        collector.shutdown()


@pytest.mark.sim
@pytest.mark.slow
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
                assert t.data[DEMONSTRATOR_ACTION_KEY].shape == (12, 11)
            torch.nn.init.constant_(policy.learner.module.bias, -0.2)
            collector.update_policy_weights_(TensorDict.from_module(policy))
            new = torch.full((12, 11), -0.2)
            later = []
            while not any(torch.allclose(t.data["action"], new) for t in later):
                assert len(later) < 12, "Ray actors never acted with the pushed weights"
                later.extend(split_trajectories(next(batches)))
    finally:
        collector.shutdown()


@pytest.mark.sim
@pytest.mark.render
def test_collector_slots_render_the_robot_from_decimated_meshes_when_asked() -> None:
    skills = ["MiniHAB-PickApple-v0", "MiniHAB-OpenDrawer-v0"]
    plain = {s.robot_mesh_keep for w in worker_factories(skills) for s in w.slots}
    lod = {
        s.robot_mesh_keep for w in worker_factories(skills, robot_mesh_keep=0.25) for s in w.slots
    }
    assert plain == {None} and lod == {0.25}
    (worker, *_) = worker_factories(skills, robot_mesh_keep=0.25, obs_mode="rgb", label=False)
    env = worker.slots[0]()
    try:
        agent = type(env.base_env.gym_env.unwrapped.agent)
        assert "robot_lod" in agent.urdf_path  # the decimated copy, not ManiSkill's own URDF
    finally:
        env.close()
