"""The instruction-swap probe: its figures against an independent computation, a policy that
ignores the instruction, and the script as a user runs it."""

from __future__ import annotations

import json

import pytest
import torch
from tensordict import NonTensorStack, TensorDict

from mopa_rl.analysis.conditioning import instruction_swap, swap_table
from mopa_rl.keys import ACTION_CHUNK_KEY, ACTION_IS_PAD_KEY

from .conftest import frame_batch, tiny_policy

OWN = ("pick up the apple", "place the bowl")


def _frames(n: int = 4) -> tuple[TensorDict, list[dict]]:
    td = frame_batch(n, seed=1)
    texts = [OWN[i % 2] for i in range(n)]
    td.set("language_instruction", NonTensorStack(*texts))
    g = torch.Generator().manual_seed(2)
    td.set(ACTION_CHUNK_KEY, torch.randn(n, 4, 11, generator=g))
    pad = torch.zeros(n, 4, dtype=torch.bool)
    pad[0, 2:] = True  # the first frame's last two steps are padding
    td.set(ACTION_IS_PAD_KEY, pad)
    info = [{"skill": f"skill_{i % 2}", "instruction": t} for i, t in enumerate(texts)]
    return td, info


@torch.no_grad()
def test_the_probe_equals_an_independent_computation() -> None:
    policy = tiny_policy()
    td, info = _frames()
    (pick, place) = instruction_swap(policy, [(td, info)], list(OWN), seed=3)
    assert (pick.skill, pick.swapped, pick.frames) == ("skill_0", "place the bowl", 2)
    assert (place.skill, place.swapped, place.frames) == ("skill_1", "pick up the apple", 2)

    norm = policy.action_normalizer.normalize
    gen = lambda: torch.Generator().manual_seed(3 * 100_003)  # noqa: E731 - the batch's noise
    own = norm(policy.sample_chunk(td, gen()))
    target = norm(td[ACTION_CHUNK_KEY])
    swapped = {}
    for text in OWN:
        other = td.clone(recurse=False)
        other.set("language_instruction", NonTensorStack(*[text] * 4))
        swapped[text] = norm(policy.sample_chunk(other, gen()))

    def mse(a: torch.Tensor, b: torch.Tensor, i: int) -> float:
        steps = 2 if i == 0 else 4
        return float((a[i, :steps] - b[i, :steps]).pow(2).mean())

    # pick frames (0, 2) with the place instruction
    want_own = (mse(own, target, 0) + mse(own, target, 2)) / 2
    s = swapped["place the bowl"]
    assert pick.error_own == pytest.approx(want_own, rel=1e-5)
    assert pick.error_swapped == pytest.approx(
        (mse(s, target, 0) + mse(s, target, 2)) / 2, rel=1e-5
    )
    assert pick.change == pytest.approx((mse(s, own, 0) + mse(s, own, 2)) / 2, rel=1e-5)
    assert pick.change > 0  # a random MoPA reads its prompt
    assert pick.ratio == pytest.approx(pick.error_swapped / pick.error_own)
    table = swap_table([pick, place])
    assert "| skill_0 | place the bowl | 2 |" in table


def test_a_policy_that_ignores_the_instruction_changes_nothing() -> None:
    from mopa_rl.models import MLPConfig, PolicyConfig, make_policy

    torch.manual_seed(0)
    policy = make_policy(PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=16, depth=2)))
    td, info = _frames()
    rows = instruction_swap(policy.eval(), [(td, info)], list(OWN))
    assert all(r.change == 0.0 and r.ratio == pytest.approx(1.0) for r in rows)


@pytest.mark.slow
def test_the_script_writes_the_table(run_script, tiny_run, demo_dir, cache_dir, tmp_path) -> None:
    out = tmp_path / "swap"
    proc = run_script(
        "scripts/instruction_swap.py",
        f"checkpoint={tiny_run}",
        f"data_dir={demo_dir}",
        f"cache_dir={cache_dir}",
        "frames=12",
        "batch_size=5",
        f"out={out}",
    )
    doc = json.loads((out / "instruction_swap.json").read_text())
    assert sum(r["frames"] for r in doc["rows"]) == 12  # two skills: each frame swapped once
    assert {r["swapped"] for r in doc["rows"]} == {"pick up the apple", "place the bowl"}
    assert "| swapped to |" in proc.stdout and (out / "instruction_swap.md").is_file()


def test_the_script_needs_two_instructions(run_script, tiny_run, tmp_path) -> None:
    from mopa_rl.data.synthetic import write_synthetic_file

    one = tmp_path / "one"
    write_synthetic_file(one / "pick.h5", [6], seed=1, instruction="pick up the apple")
    proc = run_script(
        "scripts/instruction_swap.py",
        f"checkpoint={tiny_run}",
        f"data_dir={one}",
        f"cache_dir={tmp_path / 'cache'}",
        f"out={tmp_path / 'o'}",
        check=False,
    )
    assert proc.returncode != 0 and "holds one instruction" in proc.stderr
