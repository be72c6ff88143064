"""DAgger end to end on MiniHAB (demos -> tiny imitation checkpoint -> DAgger iterations), the
README's command on the whole SetTable suite, resume and roll-back of a killed iteration, the best
iteration and early stop, and the rollout staging rules (no simulator for those)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest
import torch
from tensordict import TensorDict

from mopa_rl.checkpoints import resolve
from mopa_rl.envs.minihab.demo_generation import DemoJob, generate_demos
from mopa_rl.keys import (
    ACTION_CHUNK_KEY,
    ACTION_IS_PAD_KEY,
    ACTION_KEY,
    DEMONSTRATOR_CHUNK_KEY,
    DEMONSTRATOR_CHUNK_STEPS_KEY,
    LABEL_CHUNK_IS_PAD_KEY,
    LABEL_CHUNK_KEY,
    STATE_KEY,
    image_key,
)
from mopa_rl.online.best import keep_best
from mopa_rl.online.collection import Trajectory
from mopa_rl.online.dagger import DaggerConfig, DaggerRun, beta_at, run_dagger
from mopa_rl.online.mixture import BY_DEMONSTRATOR_KEY, DEMONSTRATOR_ACTION_KEY
from mopa_rl.online.rollouts import load_rollouts, stage_rollouts, to_buffer_episode

ROOT = Path(__file__).resolve().parents[2]
SKILL = "MiniHAB-PickApple-v0"
CAMS = ("fetch_head", "fetch_hand")


def _trajectory(t: int, success: bool) -> Trajectory:
    g = torch.Generator().manual_seed(t)
    data = TensorDict(
        {
            STATE_KEY: torch.randn(t, 42, generator=g),
            ACTION_KEY: torch.rand(t, 11, generator=g),
            DEMONSTRATOR_ACTION_KEY: -torch.rand(t, 11, generator=g),
            BY_DEMONSTRATOR_KEY: torch.zeros(t, 1, dtype=torch.bool),
            "next": {
                f: torch.zeros(t, 1, dtype=torch.bool)
                for f in ("terminated", "truncated", "success", "fail")
            },
        },
        batch_size=[t],
    )
    for cam in CAMS:
        data.set(image_key(cam), torch.randint(0, 255, (t, 3, 8, 8), dtype=torch.uint8))
    data["next", "success"][-1] = success
    return Trajectory(data, "pick up the apple from the counter", 1_200_000_000 + t, success)


def test_staging_keeps_demonstrator_labels_or_successful_own_actions(tmp_path: Path) -> None:
    trajs = [_trajectory(5, False), _trajectory(7, True)]
    rows = to_buffer_episode(trajs[0], CAMS, "demonstrator")
    assert torch.equal(rows[ACTION_KEY], trajs[0].data[DEMONSTRATOR_ACTION_KEY])
    assert rows["success"].shape == (5,) and rows["success"].dtype == torch.bool
    assert torch.equal(
        to_buffer_episode(trajs[1], CAMS, "self")[ACTION_KEY], trajs[1].data["action"]
    )
    with pytest.raises(ValueError, match="labels must be"):
        to_buffer_episode(trajs[0], CAMS, "reward")

    demonstrator = stage_rollouts(tmp_path / "e", trajs, [SKILL], CAMS, "demonstrator")
    assert [(e.length, e.start, e.success) for e in demonstrator] == [(5, 0, False), (7, 5, True)]
    data, again = load_rollouts(tmp_path / "e")
    assert again == demonstrator and data.shape == (12,)
    assert torch.equal(data[5:12][ACTION_KEY], trajs[1].data[DEMONSTRATOR_ACTION_KEY])
    own = stage_rollouts(tmp_path / "s", trajs, [SKILL], CAMS, "self")
    assert [e.length for e in own] == [7]  # only the successful episode
    assert not (tmp_path / "s.tmp").exists()
    with pytest.raises(ValueError, match="matches 0 of the skills"):
        stage_rollouts(tmp_path / "x", trajs, ["MiniHAB-OpenDrawer-v0"], CAMS, "demonstrator")


def test_chunk_labels_are_staged_with_their_padding_and_needed_when_asked(tmp_path: Path) -> None:
    traj = _trajectory(5, True)
    chunk = torch.rand(5, 4, 11)
    traj.data.set(DEMONSTRATOR_CHUNK_KEY, chunk)
    # the last two states: the demonstrator's episode would end within the chunk
    traj.data.set(DEMONSTRATOR_CHUNK_STEPS_KEY, torch.tensor([4, 4, 4, 2, 1]))
    rows = to_buffer_episode(traj, CAMS, "demonstrator_chunk")
    assert torch.equal(rows[ACTION_KEY], traj.data[DEMONSTRATOR_ACTION_KEY])
    assert torch.equal(rows[LABEL_CHUNK_KEY], chunk)
    pad = rows[LABEL_CHUNK_IS_PAD_KEY]
    assert pad.dtype == torch.bool and pad.sum(-1).tolist() == [0, 0, 0, 2, 3]
    assert pad[3].tolist() == [False, False, True, True]
    staged = stage_rollouts(tmp_path / "c", [traj], [SKILL], CAMS, "demonstrator_chunk")
    data, _ = load_rollouts(tmp_path / "c")
    assert staged[0].length == 5 and torch.equal(data[LABEL_CHUNK_KEY], chunk)
    with pytest.raises(KeyError, match="collect with label_horizon=H"):
        to_buffer_episode(_trajectory(5, True), CAMS, "demonstrator_chunk")


def test_rollouts_staged_before_the_rename_still_load(tmp_path: Path) -> None:
    """``episodes.json`` of older runs names the share ``expert_share`` (the demonstrators' old
    name): a resumed run still reads it."""
    staged = stage_rollouts(tmp_path / "e", [_trajectory(5, False)], [SKILL], CAMS, "demonstrator")
    meta = tmp_path / "e" / "episodes.json"
    records = json.loads(meta.read_text())
    for r in records:
        r["expert_share"] = r.pop("demonstrator_share")
    meta.write_text(json.dumps(records))
    assert load_rollouts(tmp_path / "e")[1] == staged


def test_labels_expert_still_means_the_demonstrator_with_a_warning(tmp_path: Path) -> None:
    cfg = DaggerConfig(checkpoint=str(tmp_path / "none"), out=str(tmp_path / "o"), labels="expert")
    with (
        pytest.warns(DeprecationWarning, match="use labels=demonstrator"),
        pytest.raises(FileNotFoundError, match="does not exist"),
    ):
        DaggerRun(cfg)  # the alias is resolved before the (missing) checkpoint is looked up
    assert cfg.labels == "demonstrator"


def test_beta_schedule_decays_from_beta0() -> None:
    cfg = DaggerConfig(checkpoint="c", out="o", beta0=1.0, beta_decay=0.5)
    assert [beta_at(cfg, k) for k in (1, 2, 3)] == [1.0, 0.5, 0.25]


@pytest.fixture(scope="module")
def imitation_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """One real demo and a 4-step tiny imitation checkpoint (through scripts/train.py)."""
    root = tmp_path_factory.mktemp("imitation")
    demos, run = root / "demos", root / "run"
    generate_demos(
        DemoJob(skills=(SKILL,), episodes_per_skill=1, seed=0, out=demos, progress=False)
    )
    cmd = [
        sys.executable,
        "scripts/train.py",
        "experiment=quickstart",
        f"suite={SKILL}",
        f"data.dir={demos}",
        f"data.cache_dir={root / 'cache'}",
        "data.batch_size=4",
        "train.steps=4",
        "train.progress=false",
        "optim.ema_decay=null",  # a checkpoint without EMA weights (the quickstart preset has them)
        f"out={run}",
    ]
    proc = subprocess.run(
        cmd, cwd=ROOT, capture_output=True, text=True, timeout=600, env={**os.environ}
    )
    assert proc.returncode == 0, proc.stderr[-4000:]
    return run, root / "cache"


def _config(run: Path, out: Path, iterations: int) -> DaggerConfig:
    return DaggerConfig(
        checkpoint=str(run),
        out=str(out),
        suite=SKILL,
        iterations=iterations,
        episodes_per_skill=1,
        train_steps=2,
        eval_episodes=1,
        max_steps=12,
        progress=False,
    )


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_dagger_iterations_grow_the_buffer_with_demonstrator_labels_and_resume(
    imitation_run: tuple[Path, Path], tmp_path: Path
) -> None:
    from mopa_rl.data import make_demo_buffer
    from mopa_rl.envs import make_demonstrator, make_env

    run, cache = imitation_run
    out = tmp_path / "dagger"
    summary = run_dagger(_config(run, out, 1))
    assert [r["iteration"] for r in summary["iterations"]] == [0, 1]
    for k in (0, 1):
        results = json.loads((out / f"iter_{k}" / "results.json").read_text())
        assert list(results["skills"]) == [SKILL]
    state = json.loads((out / "state.json").read_text())
    first = state["iterations"][1]
    assert first["beta"] == 1.0 and first["train"]["steps"] == 2
    data, episodes = load_rollouts(out / "iter_1" / "rollouts")
    assert first["collected"]["appended_frames"] == sum(e.length for e in episodes) == data.shape[0]
    assert all(e.length == 12 for e in episodes)

    # Labels are the demonstrator's actions on the visited states: replay the (beta = 1,
    # demonstrator-driven) episode from its seed and ask an independent demonstrator.
    e = episodes[0]
    env = make_env(SKILL, obs_mode="state", sim_backend="cpu")
    demonstrator = make_demonstrator(env)
    td = env.reset(seed=e.seed)
    for t in range(6):
        label = demonstrator(td)["action"][0]
        assert torch.allclose(data[ACTION_KEY][t], label, atol=1e-4), t
        assert torch.allclose(data[STATE_KEY][t], td["observation", "state"][0], atol=1e-4)
        td = env.step(td.set("action", data[ACTION_KEY][t][None]))["next"]
    env.close()

    # The buffer on disk grew by exactly the appended rows, labels included.
    assert json.loads((out / "appended.json").read_text()) == {"episodes": 1, "dirty": False}
    demo_rows = len(make_demo_buffer(run.parent / "demos", cache_dir=cache, progress=False))
    grown = make_demo_buffer(
        run.parent / "demos", cache_dir=cache, append_dir=out / "appended", progress=False
    )
    assert len(grown) == demo_rows + data.shape[0]
    rows = grown.storage[demo_rows : demo_rows + data.shape[0]]
    assert torch.equal(rows[ACTION_KEY], data[ACTION_KEY])

    # Resume for one more iteration (beta halves); the first iteration is kept as it was.
    summary = run_dagger(_config(run, out, 2))
    state = json.loads((out / "state.json").read_text())
    assert state["finished"] == 2 and state["iterations"][1] == first
    assert state["iterations"][2]["beta"] == 0.5 and state["iterations"][2]["train"]["steps"] == 4
    assert [r["iteration"] for r in summary["iterations"]] == [0, 1, 2]

    # A run killed while appending leaves the marker dirty: the append folder is rebuilt from the
    # finished iterations' staged rollouts, to the same episodes.
    (out / "appended.json").write_text(json.dumps({"episodes": 3, "dirty": True}))
    run_dagger(_config(run, out, 2))
    assert json.loads((out / "appended.json").read_text()) == {"episodes": 2, "dirty": False}
    assert (out / "success_curve.png").exists() is False  # the script draws it, not the library


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_dagger_with_chunk_labels_trains_on_the_demonstrators_chunks(
    imitation_run: tuple[Path, Path], tmp_path: Path
) -> None:
    from mopa_rl.data import make_demo_buffer

    run, cache = imitation_run
    out = tmp_path / "chunks"
    # beta 0: the learner drives, so the labelled states are its own
    cfg = replace(_config(run, out, 1), labels="demonstrator_chunk", beta0=0.0)
    run_dagger(cfg)
    data, episodes = load_rollouts(out / "iter_1" / "rollouts")
    assert episodes and all(e.demonstrator_share == 0.0 for e in episodes)
    chunk, pad = data[LABEL_CHUNK_KEY], data[LABEL_CHUNK_IS_PAD_KEY]
    assert chunk.shape == (data.shape[0], 4, 11)  # H = the policy's chunk length
    # a chunk starts with the state's one-step label (up to a restore's float rounding) ...
    torch.testing.assert_close(chunk[:, 0], data[ACTION_KEY], atol=1e-3, rtol=0)
    # ... and, in the last states of a 12-step episode, pads what lies past the time limit
    full = [e for e in episodes if e.length == 12]
    assert full, [e.length for e in episodes]
    assert pad[full[0].start + 11].tolist() == [False, True, True, True]
    assert pad[full[0].start + 8].tolist() == [False] * 4
    demo_rows = len(make_demo_buffer(run.parent / "demos", cache_dir=cache, progress=False))
    grown = make_demo_buffer(
        run.parent / "demos",
        cache_dir=cache,
        append_dir=out / "appended",
        batch_size=256,
        appended_fraction=0.5,
        progress=False,
    )
    s = grown.sample()
    online = s["index"] >= demo_rows
    staged = s["index"][online] - demo_rows
    assert online.any() and torch.equal(s[ACTION_CHUNK_KEY][online], chunk[staged])
    assert torch.equal(s[ACTION_IS_PAD_KEY][online], pad[staged])


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_dagger_script_writes_the_summary_and_curve(
    imitation_run: tuple[Path, Path], tmp_path: Path
) -> None:
    run, _ = imitation_run
    out = tmp_path / "script"
    cmd = [
        sys.executable,
        "scripts/dagger.py",
        f"checkpoint={run}",
        f"suite={SKILL}",
        "iterations=1",
        "episodes_per_skill=1",
        "train_steps=1",
        "eval_episodes=1",
        "max_steps=8",
        "labels=self",
        "progress=false",
        f"out={out}",
    ]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    assert "| iteration |" in proc.stdout and (out / "success_curve.png").stat().st_size > 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["labels"] == "self" and len(summary["iterations"]) == 2
    bad = subprocess.run(
        [*cmd[:2], f"checkpoint={out / 'nope'}", f"out={tmp_path / 'bad'}"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert bad.returncode != 0 and "nope' does not exist" in bad.stderr


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_dagger_continues_the_checkpoints_weights_moments_and_learning_rate(
    imitation_run: tuple[Path, Path], tmp_path: Path
) -> None:
    from safetensors.torch import load_file

    from mopa_rl.online.dagger import _train_config
    from mopa_rl.train.checkpoint import load_trainer_state
    from mopa_rl.train.distributed import init_distributed
    from mopa_rl.train.run import TrainingRun
    from mopa_rl.train.schedule import WarmupCosine

    run_dir, _ = imitation_run
    ckpt, out = resolve(str(run_dir)), tmp_path / "d"
    cfg = _config(run_dir, out, 2)
    meta = json.loads((ckpt / "meta.json").read_text())
    o, steps = meta["config"]["optim"], meta["config"]["train"]["steps"]
    reached = o["lr"] * WarmupCosine(o["warmup_steps"], steps, o["min_lr_ratio"])(meta["step"])
    tc = _train_config(cfg, ckpt, out)
    assert tc.optim.lr == pytest.approx(reached) and tc.optim.lr < o["lr"]
    assert _train_config(replace(cfg, lr=1e-4), ckpt, out).optim.lr == 1e-4

    tc.optim.ema_decay = 0.9  # the checkpoint has no EMA: it must start from its weights
    run = TrainingRun(tc, init_distributed("cpu"), out / "train")
    run.start_from(ckpt)
    weights = load_file(ckpt / "model.safetensors")
    for name, value in run.policy.state_dict().items():
        assert torch.equal(value, weights[name]), name
    for name, value in run.ema.module.state_dict().items():
        assert torch.equal(value, weights[name]), name
    saved = load_trainer_state(ckpt)["optimizer"]["state"]
    now = run.optimizer.state_dict()["state"]
    assert saved.keys() == now.keys() and len(saved) > 0
    for i in saved:
        assert torch.equal(saved[i]["exp_avg_sq"], now[i]["exp_avg_sq"]), i
        assert torch.equal(saved[i]["step"], now[i]["step"]), i
    # The fine-tuning's own schedule from step 0 (its warmup), not the saved run's rate.
    first = reached * WarmupCosine(tc.optim.warmup_steps, tc.train.steps, tc.optim.min_lr_ratio)(0)
    assert run.optimizer.param_groups[0]["lr"] == pytest.approx(first)
    assert run.step == 0

    # continue_optimizer=false: the same weights with fresh AdamW moments
    fresh = TrainingRun(tc, init_distributed("cpu"), out / "fresh")
    fresh.start_from(ckpt, optimizer=False)
    assert fresh.optimizer.state_dict()["state"] == {}
    assert all(torch.equal(v, weights[k]) for k, v in fresh.policy.state_dict().items())


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_readme_dagger_command_runs_on_the_whole_suite(
    imitation_run: tuple[Path, Path], tmp_path: Path
) -> None:
    """Pick, Place and Open/Close workers in one collector (their info checks differ); the
    default worker count cycles several skills per worker on a small machine. Two iterations
    (beta 1, then 0.5) with hand-offs shorter than an episode: episodes begun by the demonstrator
    alone are finished by the mixture, and TorchRL joins their frames across hand-offs (this
    crashed when learner-acted frames carried the chunk executor's keys and the others not)."""
    from mopa_rl.envs.minihab import SUITES

    suite = set(SUITES["MiniHAB-SetTable"])
    run, _ = imitation_run
    out = tmp_path / "suite"
    cmd = [
        sys.executable,
        "scripts/dagger.py",
        f"checkpoint={run}",
        "suite=MiniHAB-SetTable",
        "iterations=2",
        f"out={out}",
        # tiny settings; a worker hands over every 5 frames, an episode is 12
        "episodes_per_skill=1",
        "train_steps=1",
        "eval_episodes=1",
        "max_steps=12",
        "frames_per_batch=5",
        "progress=false",
    ]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=1200)
    assert proc.returncode == 0, proc.stderr[-4000:]
    summary = json.loads((out / "summary.json").read_text())
    assert [r["iteration"] for r in summary["iterations"]] == [0, 1, 2]
    assert set(summary["iterations"][2]["skills"]) == suite
    state = json.loads((out / "state.json").read_text())
    assert [it["beta"] for it in state["iterations"]] == [None, 1.0, 0.5]
    for k in (1, 2):
        collected = state["iterations"][k]["collected"]
        assert set(collected["per_skill"]) == suite
        assert all(s["rollouts"] >= 1 for s in collected["per_skill"].values())
        data, episodes = load_rollouts(out / f"iter_{k}" / "rollouts")
        assert {e.skill for e in episodes} == suite
        # Whole episodes only, joined across batches: done on the last frame and on no other
        # (12 steps, or fewer where a learner dropped the object and the episode failed).
        for e in episodes:
            rows = data[e.start : e.start + e.length]
            done = rows["terminated"] | rows["truncated"]
            assert 1 <= e.length <= 12 and bool(done[-1]) and not bool(done[:-1].any()), e
            assert e.length == 12 or bool(rows["terminated"][-1]), e
    _, second = load_rollouts(out / "iter_2" / "rollouts")
    # At beta 0.5 the learner acts on part of the steps (an episode begun in iteration 1 has its
    # first frames from the demonstrator alone).
    assert 0.0 < sum(e.demonstrator_share for e in second) / len(second) < 1.0
    best = summary["best"]
    assert best["iteration"] in (0, 1, 2) and not summary["stopped_early"]
    assert (out / "best").resolve() == (out / f"iter_{best['iteration']}" / "checkpoint").resolve()
    assert f"[dagger] best: iteration {best['iteration']}" in proc.stdout


def _report(mean: float, mean_return: float) -> dict:
    skill = {"mean": mean, "std": 0.0, "runs": [mean], "episodes": 1, "mean_return": mean_return}
    return {"name": "fake", "mean": mean, "skills": {SKILL: skill}}


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_dagger_keeps_the_best_iteration_stops_early_and_resumes_consistently(
    imitation_run: tuple[Path, Path], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Held-out scores by iteration, made up (evaluation is tested elsewhere): success ties at 0,
    # so the mean return decides; iteration 2 only ties iteration 1, iteration 3 is worse.
    returns = {0: 1.0, 1: 2.0, 2: 2.0, 3: 1.5}
    evaluated: list[int] = []

    def fake_evaluate(self: DaggerRun, ckpt: Path, k: int) -> dict:
        evaluated.append(k)
        return _report(0.0, returns[k])

    monkeypatch.setattr(DaggerRun, "_evaluate", fake_evaluate)
    run, _ = imitation_run
    out = tmp_path / "best"
    cfg = replace(_config(run, out, 6), patience=2)
    summary = run_dagger(cfg)
    assert [r["iteration"] for r in summary["iterations"]] == [0, 1, 2, 3]  # 2 without gain
    assert summary["stopped_early"] is True
    assert summary["best"]["iteration"] == 1 and summary["best"]["mean_return"] == 2.0
    state = json.loads((out / "state.json").read_text())
    assert state["finished"] == 3 and state["best"] == {
        k: v for k, v in summary["best"].items() if k != "link"
    }
    # Iteration 1's training checkpoint has rotated away (keep_last=2); its kept copy has not.
    step2 = Path(state["iterations"][1]["checkpoint"])
    assert step2.name == "step_00000002" and not step2.exists()
    assert json.loads((out / "best" / "meta.json").read_text())["step"] == 2
    assert resolve(out / "best") == (out / "best").resolve()
    assert [p.parent.name for p in out.glob("iter_*/checkpoint")] == ["iter_1"]

    # A stray kept copy and link the state does not back (what a run killed between keeping a
    # new best and recording it leaves): the next start links the recorded best again, drops the
    # stray copy, and with the patience spent runs nothing more.
    keep_best(out, 3, Path(state["iterations"][3]["checkpoint"]))
    evaluated.clear()
    again = run_dagger(cfg)
    assert evaluated == [] and again["best"]["iteration"] == 1 and again["stopped_early"]
    assert json.loads((out / "best" / "meta.json").read_text())["step"] == 2
    assert not (out / "iter_3" / "checkpoint").exists() and not (out / "iter_4").exists()
    assert json.loads((out / "state.json").read_text())["finished"] == 3


@pytest.mark.sim
@pytest.mark.slow
def test_dagger_runs_the_state_only_baseline_in_state_mode(
    imitation_run: tuple[Path, Path], tmp_path: Path
) -> None:
    """A policy that reads no camera collects (and is evaluated) in state mode, its appended
    rows hold no images, and the iteration trains and records as for MoPA."""
    _, cache = imitation_run
    demos = imitation_run[0].parent / "demos"
    run = tmp_path / "smlp"
    cmd = [
        sys.executable,
        "scripts/train.py",
        "experiment=state_mlp",
        f"suite={SKILL}",
        f"data.dir={demos}",
        f"data.cache_dir={cache}",
        "data.batch_size=4",
        "train.steps=4",
        "model.mlp.width=32",
        "train.progress=false",
        f"out={run}",
    ]
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-4000:]
    out = tmp_path / "dagger"
    summary = run_dagger(_config(run, out, iterations=1))
    assert [r["iteration"] for r in summary["iterations"]] == [0, 1]
    data, staged = load_rollouts(out / "iter_1" / "rollouts")
    assert staged and data.shape[0] == sum(e.length for e in staged)
    assert ("observation", "image") not in data.keys(True)  # collected without cameras
