"""Demo buffer: rows against the raw arrays, chunks at episode ends, statistics, appending."""

from __future__ import annotations

import itertools
from pathlib import Path

import h5py
import numpy as np
import pytest
import torch
from tensordict import TensorDict
from torchrl.data.vla.schema import validate_vla_tensordict

from mopa_rl.data import (
    EPISODE_ID_KEY,
    INSTRUCTION_ID_KEY,
    SKILL_ID_KEY,
    STEP_INDEX_KEY,
    DemoFormatError,
    make_demo_buffer,
)
from mopa_rl.embodiment import FETCH
from mopa_rl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    DONE_KEY,
    FAIL_KEY,
    INSTRUCTION_KEY,
    LABEL_CHUNK_IS_PAD_KEY,
    LABEL_CHUNK_KEY,
    STATE_KEY,
    SUCCESS_KEY,
    TERMINATED_KEY,
    TRUNCATED_KEY,
    image_key,
)

WHOLE_BODY = [0, 1, 2, 3, 4, 5, 6, 7, 10, 11, 12]  # native Fetch indices of the 11-D action


def raw_state(obs: dict) -> np.ndarray:
    a, e = obs["agent"], obs["extra"]
    parts = [
        a["qpos"],
        a["qvel"],
        e["tcp_pose_wrt_base"],
        e["obj_pose_wrt_base"],
        e["goal_pos_wrt_base"],
    ]
    return np.concatenate([*parts, e["is_grasped"][:, None].astype(np.float32)], axis=1)


def test_every_stored_row_matches_the_raw_arrays(suite: dict) -> None:
    buf = make_demo_buffer(suite["root"], cache_dir=suite["cache"], progress=False)
    assert buf.skills == ["pick/013_apple", "place/024_bowl"]
    assert buf.instructions == ["pick up the apple", "place the bowl"]
    rows = buf.storage.get(torch.arange(len(buf)))
    assert len(buf) == sum(ep["actions"].shape[0] for ep in suite["episodes"]) == 25
    start = 0
    for e, ep in enumerate(suite["episodes"]):
        t = ep["actions"].shape[0]
        r = rows[start : start + t]
        for cam in FETCH.cameras:  # observations 0..T-1 (the final one has no action), CHW
            hwc = r.get(image_key(cam)).permute(0, 2, 3, 1).numpy()
            np.testing.assert_array_equal(hwc, ep["obs"]["sensor_data"][cam]["rgb"][:t])
        np.testing.assert_array_equal(r.get(STATE_KEY).numpy(), raw_state(ep["obs"])[:t])
        np.testing.assert_array_equal(r.get(ACTION_KEY).numpy(), ep["actions"][:, WHOLE_BODY])
        for key, name in (
            (TERMINATED_KEY, "terminated"),
            (TRUNCATED_KEY, "truncated"),
            (SUCCESS_KEY, "success"),
            (FAIL_KEY, "fail"),
        ):
            np.testing.assert_array_equal(r.get(key).squeeze(-1).numpy(), ep[name])
        done = ep["terminated"] | ep["truncated"]
        done[-1] = True
        np.testing.assert_array_equal(r.get(DONE_KEY).squeeze(-1).numpy(), done)
        assert r.get(EPISODE_ID_KEY).tolist() == [e] * t
        assert r.get(STEP_INDEX_KEY).tolist() == list(range(t))
        assert [buf.skills[i] for i in r.get(SKILL_ID_KEY).tolist()] == [suite["skills"][e]] * t
        assert [buf.instructions[i] for i in r.get(INSTRUCTION_ID_KEY).tolist()] == [
            suite["instructions"][e]
        ] * t
        assert buf.meta.episodes.source[e].endswith(f"#traj_{e if e < 3 else e - 3}")
        start += t


def _expected_chunk(actions: np.ndarray, t: int, h: int) -> tuple[np.ndarray, np.ndarray]:
    """a[t..t+H-1], repeating the last action past the end, and the pad mask."""
    idx = np.minimum(np.arange(t, t + h), len(actions) - 1)
    return actions[idx][:, WHOLE_BODY], np.arange(t, t + h) >= len(actions)


@pytest.mark.parametrize("horizon", [1, 4, 9])
def test_chunks_are_padded_at_the_episode_end_and_never_cross_it(suite: dict, horizon: int) -> None:
    buf = make_demo_buffer(
        suite["root"], horizon=horizon, cache_dir=suite["cache"], batch_size=4000, progress=False
    )
    sample = buf.sample()
    assert sample.get(ACTION_CHUNK_KEY).shape == (4000, horizon, 11)
    assert sample.get(ACTION_IS_PAD_KEY).shape == (4000, horizon)
    seen = set()
    for e, t, chunk, pad, idx in zip(
        sample.get(EPISODE_ID_KEY).tolist(),
        sample.get(STEP_INDEX_KEY).tolist(),
        sample.get(ACTION_CHUNK_KEY).numpy(),
        sample.get(ACTION_IS_PAD_KEY).numpy(),
        sample.get("index").tolist(),
        strict=True,
    ):
        want, want_pad = _expected_chunk(suite["episodes"][e]["actions"], t, horizon)
        np.testing.assert_array_equal(chunk, want)
        np.testing.assert_array_equal(pad, want_pad)
        assert int(buf.meta.episodes.start[e]) + t == idx
        seen.add((e, t))
    assert len(seen) == 25  # every row was drawn, the last step of each episode included
    last = sample.get(STEP_INDEX_KEY) == buf.meta.episodes.length[sample.get(EPISODE_ID_KEY)] - 1
    assert (
        sample.get(ACTION_IS_PAD_KEY)[last, 1:].all()
        and not sample.get(ACTION_IS_PAD_KEY)[:, 0].any()
    )


def test_sample_follows_the_vla_schema(suite: dict) -> None:
    buf = make_demo_buffer(suite["root"], cache_dir=suite["cache"], batch_size=6, progress=False)
    s = buf.sample()
    assert validate_vla_tensordict(s) == []
    assert s.get(image_key("fetch_head")).dtype == torch.uint8 and s.get(
        image_key("fetch_hand")
    ).shape == (6, 3, 16, 16)
    assert s.get(STATE_KEY).dtype == torch.float32 and s.get(STATE_KEY).shape == (6, 42)
    texts = s.get(INSTRUCTION_KEY).tolist()
    assert texts == [buf.instructions[i] for i in s.get(INSTRUCTION_ID_KEY).tolist()]
    trace = buf.trace(s)
    assert [t["instruction"] for t in trace] == texts and all(
        "#traj_" in t["source"] for t in trace
    )


def test_norm_stats_are_exact_on_small_data(suite: dict) -> None:
    buf = make_demo_buffer(suite["root"], cache_dir=suite["cache"], progress=False)
    assert buf.meta.built and (buf.meta.path / "norm_stats.json").exists()
    # A second run reads the statistics back from the cache's norm_stats.json.
    cached = make_demo_buffer(suite["root"], cache_dir=suite["cache"], progress=False)
    assert not cached.meta.built
    state = np.concatenate([raw_state(ep["obs"])[:-1] for ep in suite["episodes"]]).astype(
        np.float64
    )
    action = np.concatenate([ep["actions"][:, WHOLE_BODY] for ep in suite["episodes"]]).astype(
        np.float64
    )
    for (name, x), st in itertools.product(
        (("state", state), ("action", action)), (buf.norm_stats, cached.norm_stats)
    ):
        st = st[name]
        assert st.count == 25
        np.testing.assert_allclose(st.mean.numpy(), x.mean(0), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(st.std.numpy(), x.std(0), rtol=1e-6, atol=1e-6)
        np.testing.assert_allclose(
            st.q01.numpy(), np.quantile(x, 0.01, axis=0), rtol=1e-6, atol=1e-6
        )
        np.testing.assert_allclose(
            st.q99.numpy(), np.quantile(x, 0.99, axis=0), rtol=1e-6, atol=1e-6
        )


def test_cache_is_reused_and_rebuilt_when_a_source_changes(suite: dict, make_file) -> None:
    kwargs = {"cache_dir": suite["cache"], "progress": False}
    first = make_demo_buffer(suite["root"], **kwargs)
    assert first.meta.built
    again = make_demo_buffer(suite["root"], **kwargs)
    assert not again.meta.built and again.meta.path == first.meta.path
    # json content changes (same size is not enough to fool the digest)
    jp = suite["files"][0].with_suffix(".json")
    jp.write_text(jp.read_text().replace('"episode_seed": 1000', '"episode_seed": 9000'))
    changed = make_demo_buffer(suite["root"], **kwargs)
    assert changed.meta.built and changed.meta.path != first.meta.path
    assert not first.meta.path.exists(), "the stale entry of the same files is removed"
    assert changed.meta.episodes.seed[0] == 9000
    # h5 rewritten (size and mtime change)
    make_file(suite["files"][1], [4, 6, 2], seed=5)
    rebuilt = make_demo_buffer(suite["root"], **kwargs)
    assert rebuilt.meta.built and len(rebuilt) == 27
    assert make_demo_buffer(suite["root"], horizon=2, batch_size=3, **kwargs).meta.built is False
    assert make_demo_buffer(suite["root"], rebuild=True, **kwargs).meta.built


def _stream(buf, n: int) -> list[torch.Tensor]:
    return [buf.sample().get("index") for _ in range(n)]


@pytest.mark.parametrize("sampling", ["uniform", "skill_balanced"])
def test_sampling_is_seeded(suite: dict, sampling: str) -> None:
    kw = {"cache_dir": suite["cache"], "batch_size": 8, "sampling": sampling, "progress": False}
    a = _stream(make_demo_buffer(suite["root"], seed=3, **kw), 5)
    b = _stream(make_demo_buffer(suite["root"], seed=3, **kw), 5)
    c = _stream(make_demo_buffer(suite["root"], seed=4, **kw), 5)
    assert all(torch.equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(torch.equal(x, y) for x, y in zip(a, c, strict=True))


@pytest.mark.parametrize("prefetch", [0, 1])
@pytest.mark.parametrize("sampling", ["uniform", "skill_balanced"])
def test_resumed_stream_equals_the_uninterrupted_one(
    suite: dict, tmp_path: Path, prefetch: int, sampling: str
) -> None:
    kw = {
        "cache_dir": suite["cache"],
        "batch_size": 8,
        "sampling": sampling,
        "prefetch": prefetch,
        "seed": 11,
        "progress": False,
    }
    full = _stream(make_demo_buffer(suite["root"], **kw), 10)
    first = make_demo_buffer(suite["root"], **kw)
    head = _stream(first, 4)
    torch.save(first.state_dict(), tmp_path / "sampler.pt")
    resumed = make_demo_buffer(suite["root"], **kw)
    resumed.load_state_dict(torch.load(tmp_path / "sampler.pt", weights_only=True))
    tail = _stream(resumed, 6)
    assert all(torch.equal(x, y) for x, y in zip(full, head + tail, strict=True))


def test_skill_balanced_sampling_equalises_skills(suite: dict) -> None:
    kw = {"cache_dir": suite["cache"], "batch_size": 20000, "progress": False}
    uniform = make_demo_buffer(suite["root"], **kw).sample().get(SKILL_ID_KEY)
    balanced = make_demo_buffer(suite["root"], sampling="skill_balanced", **kw).sample()
    # uniform over steps: pick has 15 of 25 rows; balanced: half each, uniform within a skill
    assert abs(uniform.eq(0).float().mean().item() - 15 / 25) < 0.02
    assert abs(balanced.get(SKILL_ID_KEY).eq(0).float().mean().item() - 0.5) < 0.02
    pick_rows = balanced.get("index")[balanced.get(SKILL_ID_KEY) == 0]
    assert torch.bincount(pick_rows, minlength=15)[:15].min() > 0.8 * len(pick_rows) / 15


def _episode_td(t: int, fill: float) -> TensorDict:
    td = TensorDict(batch_size=[t])
    for cam in FETCH.cameras:
        td.set(image_key(cam), torch.full((t, 3, 16, 16), int(fill), dtype=torch.uint8))
    td.set(STATE_KEY, torch.full((t, 42), fill))
    td.set(ACTION_KEY, torch.arange(t, dtype=torch.float32)[:, None].expand(t, 11) + fill)
    return td


def test_appended_episodes_are_sampled_persisted_and_kept_out_of_the_cache(
    suite: dict, tmp_path: Path
) -> None:
    kw = {"cache_dir": suite["cache"], "horizon": 3, "batch_size": 4000, "progress": False}
    buf = make_demo_buffer(suite["root"], append_dir=tmp_path / "dagger", append_shard_rows=8, **kw)
    demo_meta = (buf.meta.path / "meta.json").read_text()
    e1 = buf.append_episode(
        _episode_td(5, 100.0), skill="dagger/pick", instruction="pick up the apple", seed=42
    )
    e2 = buf.append_episode(
        _episode_td(6, 200.0), skill="dagger/pick", instruction="grab it"
    )  # new shard
    assert (e1, e2) == (5, 6) and len(buf) == 36 and len(buf.storage.shards) == 3
    assert buf.skills[-1] == "dagger/pick" and buf.instructions[-1] == "grab it"
    s = buf.sample()
    mine = s.get(EPISODE_ID_KEY) == e2
    assert mine.any()
    steps = s.get(STEP_INDEX_KEY)[mine]
    chunk = s.get(ACTION_CHUNK_KEY)[mine][:, :, 0]
    want = torch.minimum(steps[:, None] + torch.arange(3), torch.tensor(5)) + 200.0
    assert torch.equal(chunk, want)  # padded at its own end
    assert torch.equal(s.get(STATE_KEY)[mine], torch.full((int(mine.sum()), 42), 200.0))
    texts = s.get(INSTRUCTION_KEY).tolist()
    assert {texts[i] for i in mine.nonzero().squeeze(-1).tolist()} == {"grab it"}
    assert (buf.meta.path / "meta.json").read_text() == demo_meta  # the shared cache is untouched
    reopened = make_demo_buffer(suite["root"], append_dir=tmp_path / "dagger", **kw)
    assert len(reopened) == 36 and reopened.instructions == buf.instructions
    rows = reopened.storage.get(torch.arange(25, 36))
    assert torch.equal(rows.get(EPISODE_ID_KEY), torch.tensor([5] * 5 + [6] * 6))
    assert reopened.meta.episodes.seed[5] == 42
    assert len(make_demo_buffer(suite["root"], **kw)) == 25
    with pytest.raises(RuntimeError, match="without append_dir"):
        make_demo_buffer(suite["root"], **kw).append_episode(
            _episode_td(2, 1.0), skill="x", instruction="y"
        )
    with pytest.raises(ValueError, match=r"\('observation', 'state'\).*expected torch.float32"):
        bad = _episode_td(2, 1.0)
        bad.set(STATE_KEY, torch.zeros(2, 41))
        reopened.append_episode(bad, skill="x", instruction="y")


def test_appended_rows_with_a_label_chunk_train_on_it_and_demo_rows_on_their_next_actions(
    suite: dict, tmp_path: Path
) -> None:
    kw = {"cache_dir": suite["cache"], "horizon": 3, "batch_size": 4000, "progress": False}
    buf = make_demo_buffer(suite["root"], append_dir=tmp_path / "dagger", **kw)
    td = _episode_td(4, 100.0)
    # each step's label chunk is H' = 5 actions (longer than H = 3: the first 3 are used);
    # values 1000 * step + k, the last step's chunk padded after its first action
    label = (1000.0 * torch.arange(4)[:, None] + torch.arange(5)).unsqueeze(-1).expand(4, 5, 11)
    pad = torch.zeros(4, 5, dtype=torch.bool)
    pad[3, 1:] = True
    td.set(LABEL_CHUNK_KEY, label.contiguous())
    td.set(LABEL_CHUNK_IS_PAD_KEY, pad)
    chunked = buf.append_episode(td, skill="dagger/pick", instruction="pick")
    plain = buf.append_episode(_episode_td(3, 200.0), skill="dagger/pick", instruction="pick")
    s = buf.sample()
    ids, steps = s.get(EPISODE_ID_KEY), s.get(STEP_INDEX_KEY)
    chunk, is_pad = s.get(ACTION_CHUNK_KEY)[..., 0], s.get(ACTION_IS_PAD_KEY)
    mine = ids == chunked
    assert torch.equal(chunk[mine], 1000.0 * steps[mine, None] + torch.arange(3))
    assert torch.equal(is_pad[mine], pad[steps[mine], :3])
    # an appended episode without one: the chunk of its own next actions, padded at its end
    other = ids == plain
    want = torch.minimum(steps[other, None] + torch.arange(3), torch.tensor(2)) + 200.0
    assert torch.equal(chunk[other], want) and torch.equal(
        is_pad[other], steps[other, None] + torch.arange(3) > 2
    )
    demo = ids < 5  # demo rows: their next rows' actions, as without appended shards
    assert torch.equal(s.get(ACTION_KEY)[demo], s.get(ACTION_CHUNK_KEY)[demo][:, 0])
    assert set(s.keys(True, True)) == set(
        make_demo_buffer(suite["root"], **kw).sample().keys(True, True)
    )
    reopened = make_demo_buffer(suite["root"], append_dir=tmp_path / "dagger", **kw)
    r = reopened.sample()
    again = r.get(EPISODE_ID_KEY) == chunked
    assert torch.equal(
        r.get(ACTION_CHUNK_KEY)[again][..., 0],
        1000.0 * r.get(STEP_INDEX_KEY)[again, None] + torch.arange(3),
    )
    short = _episode_td(4, 1.0)
    short.set(LABEL_CHUNK_KEY, torch.zeros(4, 2, 11))
    short.set(LABEL_CHUNK_IS_PAD_KEY, torch.zeros(4, 2, dtype=torch.bool))
    with pytest.raises(ValueError, match=r"H' >= the buffer's horizon 3"):
        buf.append_episode(short, skill="dagger/pick", instruction="pick")
    no_pad = _episode_td(4, 1.0)
    no_pad.set(LABEL_CHUNK_KEY, torch.zeros(4, 3, 11))
    with pytest.raises(ValueError, match="chunk_is_pad"):
        buf.append_episode(no_pad, skill="dagger/pick", instruction="pick")


@pytest.mark.parametrize("sampling", ["uniform", "skill_balanced"])
def test_appended_fraction_draws_that_share_of_every_batch_from_appended_rows(
    suite: dict, tmp_path: Path, sampling: str
) -> None:
    kw = {
        "cache_dir": suite["cache"],
        "batch_size": 40,
        "sampling": sampling,
        "appended_fraction": 0.25,
        "seed": 2,
        "progress": False,
    }
    buf = make_demo_buffer(suite["root"], append_dir=tmp_path / "online", **kw)
    # nothing appended yet: every row is a demo row, the whole batch comes from them
    assert buf.sample().get("index").max() < 25
    buf.append_episode(_episode_td(4, 100.0), skill="dagger/pick", instruction="pick")
    seen_demo, seen_online = set(), set()
    for _ in range(20):
        idx = buf.sample().get("index")
        online = idx >= 25
        assert int(online.sum()) == 10, "a quarter of the 40 rows must be appended rows"
        seen_demo |= set(idx[~online].tolist())
        seen_online |= set(idx[online].tolist())
    assert seen_online == {25, 26, 27, 28} and len(seen_demo) > 20
    # the mixed stream is seeded and resumes like any other
    again = make_demo_buffer(suite["root"], append_dir=tmp_path / "online", **kw)
    ref = make_demo_buffer(suite["root"], append_dir=tmp_path / "online", **kw)
    assert all(torch.equal(x, y) for x, y in zip(_stream(again, 3), _stream(ref, 3), strict=True))
    with pytest.raises(ValueError, match=r"appended_fraction must be in \[0, 1\), got 1.5"):
        make_demo_buffer(suite["root"], **{**kw, "appended_fraction": 1.5})


def test_held_action_warning_is_aggregated_per_file(tmp_path: Path, make_file) -> None:
    make_file(tmp_path / "src" / "h.h5", [3, 3, 3], head_action=0.5)
    with pytest.warns(
        UserWarning, match=r"h\.h5: 3 of 3 trajectories drive held action entries \[8, 9\]"
    ):
        buf = make_demo_buffer(tmp_path / "src", cache_dir=tmp_path / "cache", progress=False)
    assert len(buf.meta.held_action_warnings) == 1


def test_parallel_conversion_equals_serial_and_reports_worker_errors(
    suite: dict, tmp_path: Path
) -> None:
    serial = make_demo_buffer(suite["root"], cache_dir=tmp_path / "a", progress=False)
    parallel = make_demo_buffer(
        suite["root"], cache_dir=tmp_path / "b", num_workers=1, progress=False
    )
    rows = torch.arange(len(serial))
    a, b = serial.storage.get(rows), parallel.storage.get(rows)
    for key in a.keys(include_nested=True, leaves_only=True):
        assert torch.equal(a.get(key), b.get(key)), key
    assert not list((tmp_path / "b").glob("*/decode-slots.bin"))
    assert parallel.norm_stats["action"].to_dict() == serial.norm_stats["action"].to_dict()
    with h5py.File(suite["files"][1], "a") as f:
        bad = f["traj_1/actions"][()]
        bad[2, 3] = np.inf
        del f["traj_1/actions"]
        f["traj_1"].create_dataset("actions", data=bad)
    with pytest.raises(DemoFormatError, match="non-finite value inf at step 2, entry 3") as err:
        make_demo_buffer(suite["root"], cache_dir=tmp_path / "c", num_workers=1, progress=False)
    assert (err.value.traj, err.value.key) == ("traj_1", "actions")


def test_an_append_killed_before_its_commit_is_ignored_on_reopen(
    suite: dict, tmp_path: Path, monkeypatch
) -> None:
    kw = {"cache_dir": suite["cache"], "append_dir": tmp_path / "dagger", "progress": False}
    buf = make_demo_buffer(suite["root"], **kw)
    buf.append_episode(_episode_td(4, 1.0), skill="s", instruction="i")
    from mopa_rl.data.append import AppendStore

    def killed(*_args, **_kwargs) -> None:
        raise KeyboardInterrupt  # the process dies after writing the rows, before the commit

    monkeypatch.setattr(AppendStore, "commit", killed)
    with pytest.raises(KeyboardInterrupt):
        buf.append_episode(_episode_td(3, 2.0), skill="s", instruction="i")
    monkeypatch.undo()
    reopened = make_demo_buffer(suite["root"], **kw)
    assert len(reopened) == 29 and len(reopened.meta.episodes) == 6
    assert reopened.append_episode(_episode_td(2, 3.0), skill="s", instruction="i") == 6
    assert len(make_demo_buffer(suite["root"], **kw)) == 31


def test_sampler_log_stays_short(suite: dict) -> None:
    buf = make_demo_buffer(
        suite["root"], cache_dir=suite["cache"], batch_size=4, prefetch=1, progress=False
    )
    for _ in range(50):
        buf.sample()
    assert len(buf.sampler._log) <= 2  # one state per batch in flight, not one per batch drawn


def test_a_buffer_without_cameras_holds_no_pixels(tmp_path: Path, make_file) -> None:
    """State-only demos (no sensor_data), or cameras=[] on RGB demos: rows without image keys,
    the same states and chunks as with cameras."""
    eps = make_file(tmp_path / "state" / "pick.h5", [5, 3], seed=4, cameras=())
    buf = make_demo_buffer(tmp_path / "state", cameras=[], cache_dir=tmp_path / "c", progress=False)
    assert buf.meta.cameras == () and buf.meta.image_hw is None
    rows = buf.storage.get(torch.arange(len(buf)))
    assert ("observation", "image") not in rows.keys(True)
    np.testing.assert_allclose(rows[STATE_KEY][:5].numpy(), raw_state(eps[0]["obs"])[:5], atol=1e-6)
    # default cameras: the file has none, so none are stored
    default = make_demo_buffer(tmp_path / "state", cache_dir=tmp_path / "c2", progress=False)
    assert default.meta.cameras == () and default.meta.state_dim == 42
    make_file(tmp_path / "rgb" / "pick.h5", [5, 3], seed=4)
    with_cams = make_demo_buffer(tmp_path / "rgb", cache_dir=tmp_path / "c3", progress=False)
    without = make_demo_buffer(
        tmp_path / "rgb", cameras=[], cache_dir=tmp_path / "c4", progress=False
    )
    a, b = with_cams.storage.get(torch.arange(8)), without.storage.get(torch.arange(8))
    assert torch.equal(a[STATE_KEY], b[STATE_KEY]) and torch.equal(a[ACTION_KEY], b[ACTION_KEY])
    assert ("observation", "image") not in b.keys(True)
    assert without.sample()[ACTION_CHUNK_KEY].shape == (64, 4, 11)
