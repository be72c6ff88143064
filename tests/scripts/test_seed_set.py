"""Training seeds end to end through the scripts: ``train.py 'seeds=[0,1]' jobs=2`` trains two
runs side by side, ``evaluate.py checkpoint=ROOT split=test`` evaluates both on the same test
episodes, and ``compare.py`` pairs two seed sets seed by seed."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import pytest

SKILL = "MiniHAB-PickApple-v0"

pytestmark = [pytest.mark.sim, pytest.mark.slow]


def test_train_two_seeds_and_evaluate_the_set_on_test_seeds(
    tmp_path: Path, run_script: Callable
) -> None:
    _run = run_script
    demos, root, evals = tmp_path / "demos", tmp_path / "set", tmp_path / "eval"
    _run("scripts/make_demos.py", f"skill={SKILL}", "episodes_per_skill=2", "seed=0",
         f"out={demos}", "progress=false")  # fmt: skip
    train = [
        "scripts/train.py",
        "experiment=quickstart",
        f"suite={SKILL}",
        f"data.dir={demos}",
        f"data.cache_dir={tmp_path / 'cache'}",
        "data.batch_size=8",
        "train.steps=2",
        "train.checkpoint_every=2",
        "train.progress=false",
    ]
    bad = _run(*train, f"out={tmp_path / 'x'}", "jobs=2", ok=False)
    assert bad.returncode != 0 and "jobs=2 runs seeds side by side" in bad.stderr
    _run(*train, f"out={root}", "seeds=[0,1]", "jobs=2")
    manifest = json.loads((root / "seeds.json").read_text())
    assert manifest["seeds"] == [0, 1] and "seed" not in manifest["config"]["train"]
    for seed in (0, 1):
        meta = json.loads(
            (root / f"seed_{seed}" / "checkpoints" / "last" / "meta.json").read_text()
        )
        assert meta["step"] == 2 and meta["config"]["train"]["seed"] == seed
        assert (root / f"seed_{seed}" / "train.log").stat().st_size > 0
    again = _run(*train, f"out={root}", "seeds=[0,1]", ok=False)  # no silent overwrite
    assert again.returncode != 0 and "already holds a run; pass resume=true" in again.stderr

    out = _run("scripts/evaluate.py", f"checkpoint={root}", f"suite={SKILL}", "split=test",
               "runs=1", "episodes=2", "workers=1", "max_steps=5", f"out={evals}")  # fmt: skip
    results = json.loads((evals / "results.json").read_text())
    assert results["protocol"]["split"] == "test" and results["seed_set"]["seeds"] == [0, 1]
    assert results["rows"][0]["name"].endswith("mean ± sd over 2 training seeds")
    episodes = [json.loads(x) for x in (evals / "episodes.jsonl").read_text().splitlines()]
    assert [(e["train_seed"], e["seed"]) for e in episodes] == [
        (0, 900_000_000),
        (0, 900_000_001),
        (1, 900_000_000),
        (1, 900_000_001),
    ]  # the test split's first seeds, the same for both training seeds
    for seed in (0, 1):
        assert (evals / f"seed_{seed}" / "results.json").is_file()
    assert "test split" in out.stdout and "95% Wilson interval" in out.stdout

    cmp = _run("scripts/compare.py", str(evals), str(evals))
    assert "2 vs 2 seeds" in cmp.stdout and "| PickApple | 4 |" in cmp.stdout
