"""Both embodiments through the same code: Fetch from MS-HAB-format files and the paper's real
dual-arm robot (17-D actions, three cameras) from a LeRobot recording. Each is trained a few steps
by the training entry, saved (training checkpoint and ``save_pretrained``), reloaded, sampled,
executed chunk-wise and served; the ablation variants train on the 17-D data too."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
from tensordict import NonTensorStack, TensorDict

from mopa_rl.checkpoints import load_trained_policy, run_config
from mopa_rl.data import make_demo_buffer
from mopa_rl.data.lerobot_export import export_lerobot
from mopa_rl.data.lerobot_mapping import LeRobotMappingError
from mopa_rl.data.lerobot_writer import LeRobotDatasetWriter
from mopa_rl.data.synthetic import write_synthetic_file
from mopa_rl.embodiment import FETCH, MOPA_DUAL_ARM, Embodiment
from mopa_rl.eval.runner import check_policy_fits_env
from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_KEY
from mopa_rl.models import FlowPolicy, PolicyConfig, make_chunk_executor, make_policy
from mopa_rl.models.variants import ablation_configs
from mopa_rl.objectives import CoupledFlowMatchingLoss
from mopa_rl.serving.network import PolicyClient, PolicyServer, PolicyServerError
from mopa_rl.train.builders import match_model_to_data
from mopa_rl.train.config import register_train_configs
from mopa_rl.train.loop import train

ROOT = Path(__file__).resolve().parents[1]
SIDE = 32  # the smallest image the tiny backbone takes (patch 16 x merge 2)
EMBODIMENTS = {"fetch": FETCH, "mopa_dual_arm": MOPA_DUAL_ARM}
TASKS = ("put the fruit into the bowl", "open the microwave door")


def write_dual_arm_recording(
    root: Path,
    lengths: tuple[int, ...],
    seed: int = 0,
    *,
    state_dim: int = MOPA_DUAL_ARM.state_dim,
    cameras: tuple[str, ...] = MOPA_DUAL_ARM.cameras,
) -> Path:
    """A LeRobot v3.0 dataset as the real robot's recorder writes it: three camera streams, the
    18-D state, the 17-D whole-body action (named as the embodiment names them), ``next.done``.
    ``state_dim``/``cameras``: a recording that does not fit (the bad-input tests)."""
    emb = MOPA_DUAL_ARM
    names = list(emb.state_names) if state_dim == emb.state_dim else None
    feats = {
        **{
            f"observation.images.{cam}": {"dtype": "image", "shape": [SIDE, SIDE, 3], "names": None}
            for cam in cameras
        },
        "observation.state": {"dtype": "float32", "shape": [state_dim], "names": names},
        "action": {"dtype": "float32", "shape": [emb.action_dim], "names": list(emb.action_names)},
        "next.done": {"dtype": "bool", "shape": [1], "names": None},
    }
    rng = np.random.default_rng(seed)
    with LeRobotDatasetWriter(root, feats, fps=30, robot_type=emb.name) as writer:
        for i, t in enumerate(lengths):
            done = np.zeros(t, dtype=bool)
            done[-1] = True
            frames = {
                f"observation.images.{cam}": rng.integers(0, 256, (t, SIDE, SIDE, 3), np.uint8)
                for cam in cameras
            }
            frames |= {
                "observation.state": rng.normal(size=(t, state_dim)).astype(np.float32),
                "action": rng.normal(size=(t, emb.action_dim)).astype(np.float32),
                "next.done": done,
            }
            writer.add_episode(frames, TASKS[i % len(TASKS)])
    return root


@pytest.fixture(scope="module")
def data(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Per embodiment: its demos (a folder of ``.h5`` files / a LeRobot dataset folder)."""
    root = tmp_path_factory.mktemp("demos")
    fetch = root / "fetch"
    fetch.mkdir()
    write_synthetic_file(
        fetch / "pick.h5", [9, 7], seed=1, image_hw=(SIDE, SIDE), instruction=TASKS[0]
    )
    dual = write_dual_arm_recording(root / "dual_arm", (9, 7, 8))
    return {"fetch": fetch, "mopa_dual_arm": dual}


@pytest.fixture(scope="module")
def cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("cache")


def _train_cfg(demos: Path, cache: Path, out: Path, *overrides: str):
    """``scripts/train.py``'s composed config (same YAML files, same schema) for a tiny run."""
    register_train_configs()
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(
            "train",
            overrides=[
                f"data.dir={demos}",
                f"data.cache_dir={cache}",
                f"out={out}",
                f"model.image_size=[{SIDE},{SIDE}]",
                "data.batch_size=4",
                "data.prefetch=0",
                "train.steps=2",
                "train.checkpoint_every=2",
                "train.log_every=1",
                "train.progress=false",
                "train.threads=1",
                "train.device=cpu",
                *overrides,
            ],
        )


def _robot_overrides(name: str) -> list[str]:
    # Fetch is the presets' default; the dual-arm robot has an experiment preset (its embodiment,
    # its state size from the data); the command-line values above still win.
    return [] if name == "fetch" else [f"experiment={name}"]


@pytest.fixture(scope="module")
def runs(data, cache, tmp_path_factory) -> dict[str, Path]:
    """Per embodiment: a two-step training run of the training entry on its demos."""
    out = {}
    for name, demos in data.items():
        run = tmp_path_factory.mktemp(f"run_{name}")
        train(_train_cfg(demos, cache, run, *_robot_overrides(name)))
        out[name] = run
    return out


def _observation(policy: FlowPolicy, emb: Embodiment, batch: int, seed: int):
    """A ``(batch,)`` policy input with the embodiment's cameras and the policy's state size."""
    g = torch.Generator().manual_seed(seed)
    images = {
        cam: torch.randint(0, 256, (batch, 3, SIDE, SIDE), dtype=torch.uint8, generator=g)
        for cam in emb.cameras
    }
    return TensorDict(
        {
            "observation": {
                "image": images,
                "state": torch.randn(batch, policy.cfg.state_dim, generator=g),
            },
            "language_instruction": NonTensorStack(*[TASKS[i % 2] for i in range(batch)]),
        },
        batch_size=[batch],
    )


@pytest.mark.parametrize("name", sorted(EMBODIMENTS))
def test_train_save_reload_sample_and_execute_with_the_same_code(
    name: str, runs: dict[str, Path], tmp_path: Path
) -> None:
    emb = EMBODIMENTS[name]
    policy = load_trained_policy(runs[name])  # the training checkpoint (run/checkpoints/last)
    assert policy.embodiment == emb and policy.cameras == emb.cameras
    want_state = 42 if name == "fetch" else 18
    assert policy.cfg.state_dim == want_state
    recorded = run_config(runs[name] / "checkpoints" / "last")  # the values it was built with
    assert recorded["model"]["state_dim"] == want_state and recorded["data"]["embodiment"] == name
    policy.save_pretrained(tmp_path / "hf")
    back = FlowPolicy.from_pretrained(tmp_path / "hf")
    td = _observation(policy, emb, batch=2, seed=0)
    with torch.no_grad():
        policy.set_seed(5)
        chunk = policy(td.clone())[ACTION_CHUNK_KEY]
        back.set_seed(5)
        again = back(td.clone())[ACTION_CHUNK_KEY]
    assert chunk.shape == (2, 4, emb.action_dim) and torch.isfinite(chunk).all()
    assert torch.equal(chunk, again)
    # The chunk executor runs n_exec = 2 actions of a chunk, then replans: no size is assumed.
    executor = make_chunk_executor(policy)
    step = td.clone().set("is_init", torch.ones(2, 1, dtype=torch.bool))
    with torch.no_grad():
        step = executor(step)
        first = step.get(ACTION_CHUNK_KEY).clone()
        step = executor(step.set("is_init", torch.zeros(2, 1, dtype=torch.bool)))
    assert step.get(ACTION_KEY).shape == (2, emb.action_dim)
    assert torch.equal(step.get(ACTION_KEY), first[:, 1])


def test_the_lerobot_recording_imports_as_the_dual_arm_robot(data, cache) -> None:
    buf = make_demo_buffer(data["mopa_dual_arm"], cache_dir=cache, batch_size=4, progress=False)
    # embodiment "auto" reads the dataset's robot_type
    assert buf.meta.embodiment == "mopa_dual_arm" and buf.meta.cameras == MOPA_DUAL_ARM.cameras
    assert (buf.meta.state_dim, buf.meta.action_dim) == (18, 17)
    assert buf.meta.instructions == list(TASKS) and len(buf.meta.episodes) == 3
    batch = buf.sample()
    assert batch.get(ACTION_CHUNK_KEY).shape == (4, 4, 17)
    assert batch.get(("observation", "image", "right_wrist")).shape == (4, 3, SIDE, SIDE)


def test_a_model_of_another_robot_than_the_data_is_refused_naming_both(data, cache) -> None:
    buf = make_demo_buffer(data["mopa_dual_arm"], cache_dir=cache, batch_size=4, progress=False)
    with pytest.raises(
        ValueError, match=r"model.embodiment='fetch' but the demos .* 'mopa_dual_arm'"
    ):
        match_model_to_data(PolicyConfig(), buf)
    with pytest.raises(ValueError, match=r"model.state_dim=42 but the demos' state .* 18 entries"):
        match_model_to_data(PolicyConfig(embodiment="mopa_dual_arm"), buf)
    cfg = PolicyConfig(embodiment="mopa_dual_arm", state_dim=None)
    match_model_to_data(cfg, buf)
    assert cfg.state_dim == 18


@pytest.mark.parametrize("variant", ablation_configs())
def test_every_ablation_variant_takes_a_training_step_on_the_17d_data(
    variant: str, data, cache
) -> None:
    buf = make_demo_buffer(data["mopa_dual_arm"], cache_dir=cache, batch_size=2, progress=False)
    yaml = OmegaConf.load(ROOT / "configs" / "model" / "variant" / f"{variant}.yaml")
    cfg = OmegaConf.merge(
        OmegaConf.structured(PolicyConfig),
        {"embodiment": "mopa_dual_arm", "state_dim": None, "image_size": [SIDE, SIDE]},
        yaml,
    )
    cfg = OmegaConf.to_object(cfg)
    match_model_to_data(cfg, buf)
    torch.manual_seed(0)
    policy = make_policy(cfg, norm_stats=buf.norm_stats)
    loss = CoupledFlowMatchingLoss(policy, generator=torch.Generator().manual_seed(0))
    out = loss(buf.sample())
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and out["loss_man"] > 0 and out["loss_mob"] > 0
    grads = [p.grad for p in policy.parameters() if p.requires_grad]
    assert any(g is not None and g.abs().sum() > 0 for g in grads)


def _request(td) -> dict:
    images = {k: v[0].permute(1, 2, 0).numpy() for k, v in td["observation", "image"].items()}
    state = td["observation", "state"][0].numpy()
    return {"images": images, "state": state, "instruction": TASKS[0]}


def test_the_server_answers_the_dual_arm_robot_and_names_bad_requests(runs) -> None:
    policy = load_trained_policy(runs["mopa_dual_arm"])
    good = _request(_observation(policy, MOPA_DUAL_ARM, batch=1, seed=1))
    with PolicyServer(policy, port=0) as server, PolicyClient(server.url) as client:
        meta = client.metadata
        assert sorted(meta["cameras"]) == sorted(MOPA_DUAL_ARM.cameras)
        assert meta["state"]["shape"] == [18] and meta["action"]["chunk_shape"] == [4, 17]
        assert meta["action"]["names"] == list(MOPA_DUAL_ARM.action_names)
        out = client.infer(**good, seed=3)
        assert out["chunk"].shape == (4, 17) and out["chunk"].dtype == np.float32
        no_wrist = {c: good["images"][c] for c in ("head", "left_wrist")}
        with pytest.raises(PolicyServerError, match="images/right_wrist: missing camera") as info:
            client.infer(no_wrist, good["state"], TASKS[0])
        assert info.value.key == "images/right_wrist"
        fetch_state = good["state"][:11]
        with pytest.raises(
            PolicyServerError, match=r"expected float32 or float64 \(18,\), got shape \(11,\)"
        ):
            client.infer(good["images"], fetch_state, TASKS[0])
        fetch_cams = {"fetch_head": good["images"]["head"], "fetch_hand": good["images"]["head"]}
        with pytest.raises(
            PolicyServerError, match=r"unknown camera\(s\) \['fetch_hand', 'fetch_head'\]"
        ):
            client.infer(fetch_cams, good["state"], TASKS[0])
        assert np.array_equal(client.infer(**good, seed=3)["chunk"], out["chunk"])  # serves on


def test_scripts_train_takes_the_robot_from_one_config_value(data, cache, tmp_path) -> None:
    """The command line a user types: a LeRobot folder and ``model.embodiment``, the state size
    from the recording; an explicit state size that does not fit says which value to pass."""
    out = tmp_path / "run"
    base = [
        sys.executable,
        str(ROOT / "scripts" / "train.py"),
        f"data.dir={data['mopa_dual_arm']}",
        f"data.cache_dir={cache}",
        f"model.image_size=[{SIDE},{SIDE}]",
        "data.batch_size=4",
        "train.steps=1",
        "train.progress=false",
        "train.threads=1",
        "train.device=cpu",
        "model.embodiment=mopa_dual_arm",
    ]
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    bad = subprocess.run(
        [*base, "model.state_dim=42", f"out={tmp_path / 'bad'}"],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert bad.returncode != 0
    assert "model.state_dim=42 but the demos' state" in bad.stderr
    assert "set model.state_dim=18" in bad.stderr
    ok = subprocess.run([*base, f"out={out}"], capture_output=True, text=True, env=env, timeout=300)
    assert ok.returncode == 0, ok.stderr[-3000:]
    policy = load_trained_policy(out)
    assert policy.embodiment == MOPA_DUAL_ARM and policy.cfg.state_dim == 18
    assert json.loads((out / "config.json").read_text())["model"]["state_dim"] == 18


def test_the_state_only_baseline_trains_on_the_17d_data_without_pixels(data, cache) -> None:
    buf = make_demo_buffer(
        data["mopa_dual_arm"], cache_dir=cache, batch_size=4, cameras=[], progress=False
    )
    assert buf.meta.cameras == ()
    cfg = PolicyConfig(architecture="state_mlp", embodiment="mopa_dual_arm", state_dim=None)
    match_model_to_data(cfg, buf)
    policy = make_policy(cfg, norm_stats=buf.norm_stats)
    out = CoupledFlowMatchingLoss(policy, generator=torch.Generator().manual_seed(0))(buf.sample())
    out["loss"].backward()
    assert torch.isfinite(out["loss"]) and policy.cfg.state_dim == 18
    with torch.no_grad():
        chunk = policy(buf.sample().exclude(ACTION_CHUNK_KEY))[ACTION_CHUNK_KEY]
    assert chunk.shape == (4, 4, 17)


def test_evaluating_a_policy_in_another_robots_simulation_names_both(runs) -> None:
    fetch_env = SimpleNamespace(
        env_id="MiniHAB-PickApple-v0", embodiment=FETCH, cameras=FETCH.cameras
    )
    check_policy_fits_env(load_trained_policy(runs["fetch"]), fetch_env)  # fits: no error
    dual = load_trained_policy(runs["mopa_dual_arm"])
    with pytest.raises(ValueError, match=r"'mopa_dual_arm' \(17-D actions\) .* 'fetch' \(11-D\)"):
        check_policy_fits_env(dual, fetch_env)


def test_make_policy_takes_a_null_state_size_from_the_embodiment_or_says_what_to_set() -> None:
    cfg = PolicyConfig(architecture="state_mlp", embodiment="mopa_dual_arm", state_dim=None)
    assert make_policy(cfg).cfg.state_dim == 18
    with pytest.raises(ValueError, match=r"model.state_dim is null and embodiment 'fetch'"):
        make_policy(PolicyConfig(architecture="state_mlp", state_dim=None))


def test_the_dual_arm_buffer_exports_to_lerobot_and_back_with_its_names(
    data, cache, tmp_path
) -> None:
    buf = make_demo_buffer(data["mopa_dual_arm"], cache_dir=cache, batch_size=4, progress=False)
    out = export_lerobot(buf, tmp_path / "again")
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["robot_type"] == "mopa_dual_arm"
    assert info["features"]["observation.state"]["names"] == list(MOPA_DUAL_ARM.state_names)
    assert info["features"]["action"]["names"] == list(MOPA_DUAL_ARM.action_names)
    back = make_demo_buffer(out, cache_dir=tmp_path / "cache", batch_size=4, progress=False)
    rows, again = buf.storage.get(torch.arange(24)), back.storage.get(torch.arange(24))
    for key in (ACTION_KEY, ("observation", "state"), ("observation", "image", "left_wrist")):
        assert torch.equal(rows.get(key), again.get(key)), key


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"cameras": ("head", "left_wrist")}, "'observation.images.right_wrist'"),
        ({"state_dim": 11}, "has 11 entries; embodiment 'mopa_dual_arm' expects 18"),
    ],
)
def test_a_recording_that_does_not_fit_the_robot_names_the_feature(
    change: dict, words: str, tmp_path: Path
) -> None:
    root = write_dual_arm_recording(tmp_path / "bad", (3, 2), **change)
    with pytest.raises(LeRobotMappingError, match=re.escape(words)):
        make_demo_buffer(root, cache_dir=tmp_path / "cache", progress=False)
