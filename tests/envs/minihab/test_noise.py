"""DART demos: the executed action is noisy, the recorded label is the demonstrator's clean action
for the state the noise led to; schedule, seeding, the kept/dropped failures and the file layout."""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
import torch

from mopa_rl.data import make_demo_buffer
from mopa_rl.embodiment import FETCH
from mopa_rl.envs import make_demonstrator, make_env
from mopa_rl.envs.minihab.demo_generation import DemoJob, generate_demos
from mopa_rl.envs.minihab.noise import NOISE_GROUPS, DemoNoise
from mopa_rl.envs.minihab.recording import record_episode

SKILL = "MiniHAB-PickApple-v0"


def test_noise_groups_cover_fetchs_whole_body_action_once() -> None:
    idx = sorted(i for g in NOISE_GROUPS.values() for i in g)
    assert idx == list(range(FETCH.action_dim))
    sigma = DemoNoise(arm=0.1, gripper=0.2, torso=0.3, base=0.4).sigma()
    assert sigma.tolist() == [0.1] * 7 + [0.2, 0.3, 0.4, 0.4]


def test_schedule_is_seeded_and_follows_the_window() -> None:
    noise = DemoNoise(arm=0.5, episodes=0.5, start=3, stop=6)
    picked = [noise.for_episode(s) is not None for s in range(400)]
    assert 0.4 < np.mean(picked) < 0.6  # about half the episodes, decided by seed
    assert picked == [noise.for_episode(s) is not None for s in range(400)]
    seed = picked.index(True)
    a, b = noise.for_episode(seed), noise.for_episode(seed)
    action = np.zeros(11, dtype=np.float32)
    outs = [a.perturb(t, action) for t in range(8)]
    assert all(np.array_equal(o, b.perturb(t, action)) for t, o in enumerate(outs))
    for t, out in enumerate(outs):
        moved = not np.array_equal(out, action)
        assert moved == (3 <= t < 6), t
        assert np.all(out[7:] == 0)  # only the arm is noised
    assert DemoNoise().for_episode(0) is None and not DemoNoise(episodes=0, arm=1).enabled
    with pytest.raises(ValueError, match=r"noise\.arm"):
        DemoNoise(arm=-0.1)


@pytest.mark.sim
def test_recorded_labels_are_the_demonstrators_clean_actions_on_the_noisy_states() -> None:
    env = make_env(SKILL, obs_mode="state", sim_backend="cpu")
    demonstrator = make_demonstrator(env)
    try:
        noise = DemoNoise(arm=0.3, base=0.3, stop=40)
        rec = record_episode(env, demonstrator, seed=11, noise=noise)
        labels = rec.writer_kwargs["actions"]
        executed = rec.writer_kwargs["step_data"]["executed_actions"]
        assert rec.noisy and executed.shape == labels.shape
        assert np.abs(executed[:40] - labels[:40]).max() > 0.1  # the noise was executed
        np.testing.assert_array_equal(executed[40:], labels[40:])  # the window closed at 40
        # Replay the executed actions: at every state the demonstrator's own action is the label.
        td = env.reset(seed=11)
        for t in range(min(len(labels), 60)):
            clean = FETCH.to_robot_action(demonstrator(td.clone())["action"].clamp(-1, 1))[0]
            np.testing.assert_allclose(clean.numpy(), labels[t], atol=1e-6)
            act = FETCH.from_robot_action(torch.from_numpy(executed[t]))[None]
            td = env.step(td.set("action", act))["next"]
        clean_rec = record_episode(env, demonstrator, seed=11)
        assert not clean_rec.noisy and "step_data" not in clean_rec.writer_kwargs
    finally:
        env.close()


@pytest.mark.sim
@pytest.mark.slow
def test_generation_keeps_or_drops_failed_noisy_episodes(tmp_path) -> None:
    # Strong noise on the whole episode: the apple is rarely grasped and held still at the end.
    loud = dict(arm=0.6, gripper=0.6, base=0.6)
    kept = generate_demos(
        DemoJob((SKILL,), 2, 0, tmp_path / "kept", obs_mode="state", progress=False,
                noise=DemoNoise(**loud, keep_failed=True))
    )[SKILL]  # fmt: skip
    assert kept["kept"] == 2 and kept["noisy_episodes"] == kept["attempted"]
    assert kept["noisy_failed_kept"] == len(kept["kept_failed_seeds"]) >= 1
    records = json.loads((tmp_path / "kept" / f"{SKILL}.json").read_text())["episodes"]
    assert [r["noisy"] for r in records] == [True, True]
    assert sorted(r["episode_seed"] for r in records if not r["success"]) == sorted(
        kept["kept_failed_seeds"]
    )
    with h5py.File(tmp_path / "kept" / f"{SKILL}.h5") as f:
        assert f["traj_0/executed_actions"].shape == f["traj_0/actions"].shape
    buf = make_demo_buffer(tmp_path / "kept", cameras=[], cache_dir=tmp_path / "c", progress=False)
    assert buf.meta.num_frames == sum(r["elapsed_steps"] for r in records)  # the reader takes them
    dropped = generate_demos(
        DemoJob((SKILL,), 1, 0, tmp_path / "dropped", obs_mode="state", progress=False,
                noise=DemoNoise(**loud), max_attempts_factor=3.0)
    )[SKILL]  # fmt: skip
    assert dropped["kept_failed_seeds"] == [] and dropped["successful"] == dropped["kept"]
    assert dropped["noisy_failed_dropped"] == len(dropped["failed_seeds"])
