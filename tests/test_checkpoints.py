"""The run and checkpoint layout (``mopa_rl.checkpoints``): resolving what ``checkpoint=`` means,
loading trained policies (EMA by default) from checkpoints laid out by hand exactly as earlier
versions wrote them, and clear errors."""

from __future__ import annotations

import json
import os
from pathlib import Path

import pytest
import torch
from safetensors.torch import load_file, save_file

from mopa_rl.checkpoints import load_trained_policy, resolve, run_config, step_dir
from mopa_rl.models import MLPConfig, MoPAPolicy, PolicyConfig, StateMLPPolicy, make_policy
from mopa_rl.normalization import NormStats


def _policy(seed: int = 0) -> StateMLPPolicy:
    torch.manual_seed(seed)
    stats = {
        "state": NormStats(torch.zeros(42), torch.ones(42), -torch.ones(42), torch.ones(42)),
        "action": NormStats(torch.zeros(11), torch.ones(11), -torch.ones(11), torch.ones(11)),
    }
    cfg = PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=16, depth=1))
    return make_policy(cfg, norm_stats=stats)


def _old_run(root: Path, step: int = 5) -> tuple[Path, dict, dict]:
    """A training run written file by file in the layout of the checkpoints made before the
    layout had one owner (no project writer involved): returns (run, raw weights, EMA weights)."""
    policy = _policy()
    ckpt = root / "checkpoints" / f"step_{step:08d}"
    ckpt.mkdir(parents=True)
    meta = {"format": 1, "policy": policy.cfg.to_dict(), "embodiment": policy.embodiment.to_dict()}
    (ckpt / "config.json").write_text(json.dumps(meta))
    raw = {k: v.contiguous() for k, v in policy.state_dict().items()}
    save_file(raw, ckpt / "model.safetensors")
    ema = {k: v + 0.5 if v.is_floating_point() else v for k, v in raw.items()}
    save_file({**ema, "n_averaged": torch.tensor(12)}, ckpt / "ema.safetensors")
    torch.save({"step": step}, ckpt / "trainer_state.pt")
    (ckpt / "meta.json").write_text(json.dumps({"step": step, "config": {"train": {"steps": 9}}}))
    os.symlink(ckpt.name, root / "checkpoints" / "last")
    return root, raw, ema


def _same(policy: torch.nn.Module, weights: dict) -> bool:
    state = policy.state_dict()
    return state.keys() == weights.keys() and all(torch.equal(state[k], weights[k]) for k in state)


def test_an_old_run_loads_through_every_name_for_its_checkpoint(tmp_path: Path) -> None:
    run, raw, ema = _old_run(tmp_path / "run")
    ckpt = step_dir(run, 5)
    for name in (run, str(run), run / "checkpoints" / "last", ckpt):
        assert resolve(name) == ckpt.resolve()
    policy = load_trained_policy(run)
    assert isinstance(policy, StateMLPPolicy) and not policy.training
    assert _same(policy, ema)  # EMA weights by default, "n_averaged" left out
    assert _same(load_trained_policy(ckpt, ema=False), raw)
    assert not _same(load_trained_policy(ckpt), raw)
    assert run_config(ckpt) == {"train": {"steps": 9}}
    with pytest.raises(TypeError, match="StateMLPPolicy"):
        load_trained_policy(run, expected=MoPAPolicy)


def test_a_policy_folder_without_training_files_loads_its_weights(tmp_path: Path) -> None:
    policy = _policy(1)
    policy.save(tmp_path)
    assert resolve(tmp_path) == tmp_path.resolve()
    assert _same(load_trained_policy(tmp_path), load_file(tmp_path / "model.safetensors"))
    with pytest.raises(FileNotFoundError, match="not a training checkpoint"):
        run_config(tmp_path)


def test_bad_checkpoint_arguments_name_the_path(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match=r"checkpoint=\.\.\. is required"):
        resolve(None)
    with pytest.raises(FileNotFoundError, match=r"nowhere.*does not exist"):
        resolve(tmp_path / "nowhere")
    with pytest.raises(FileNotFoundError, match=r"neither a checkpoint folder .*checkpoints/last"):
        resolve(tmp_path)
    run, _, _ = _old_run(tmp_path / "run")
    (step_dir(run, 5) / "trainer_state.pt").unlink()  # last now points at an incomplete folder
    (step_dir(run, 5) / "model.safetensors").unlink()
    with pytest.raises(FileNotFoundError, match="not a complete checkpoint"):
        resolve(run)


def test_from_pretrained_takes_an_old_run_and_its_ema_weights(tmp_path: Path) -> None:
    from mopa_rl.models import FlowPolicy

    run, raw, ema = _old_run(tmp_path / "run")
    # A run's own config.json is the training config; the hub mixin must not feed it to __init__.
    (run / "config.json").write_text(json.dumps({"model": {}, "embodiment": "x", "suite": "s"}))
    policy = StateMLPPolicy.from_pretrained(run)
    assert isinstance(policy, StateMLPPolicy) and not policy.training and _same(policy, ema)
    assert _same(FlowPolicy.from_pretrained(step_dir(run, 5), ema=False), raw)


def test_a_seed_set_lists_its_runs_and_is_not_one_checkpoint(tmp_path: Path) -> None:
    from mopa_rl.checkpoints import SEED_SET, seed_run_dir, seed_runs, write_seed_set

    assert seed_runs(tmp_path) is None  # no manifest: not a seed set
    write_seed_set(tmp_path, [2, 0], {"config": {"lr": 1}})
    assert seed_runs(tmp_path) == {0: tmp_path / "seed_0", 2: tmp_path / "seed_2"}
    assert seed_run_dir(tmp_path, 2) == tmp_path / "seed_2"
    assert json.loads((tmp_path / SEED_SET).read_text())["config"] == {"lr": 1}
    assert not list(tmp_path.glob("*.tmp"))
    _old_run(seed_run_dir(tmp_path, 0))
    with pytest.raises(FileNotFoundError, match=r"is a seed set \(seeds\.json\).*seed_0"):
        resolve(tmp_path)
    assert resolve(seed_run_dir(tmp_path, 0)).name == "step_00000005"  # one seed's run resolves
    for body, message in (
        ("{not json", "expected"),
        (json.dumps({"seeds": [0]}), "expected"),
        (json.dumps({"runs": {}}), "no seeds"),
        (json.dumps({"layout_version": 9, "runs": {"0": "seed_0"}}), "layout version 9 is newer"),
    ):
        (tmp_path / SEED_SET).write_text(body)
        with pytest.raises(ValueError, match=message) as err:
            seed_runs(tmp_path)
        assert str(tmp_path / SEED_SET) in str(err.value)
