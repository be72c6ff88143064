"""The evaluation plan: held-out seeds per run, never a demo seed; bad requests refused."""

from __future__ import annotations

import pytest

from mopa_rl.eval.protocol import episode_plan
from mopa_rl.eval.runner import EpisodeSpec, _chunks
from mopa_rl.splits import eval_seeds, split_of


def test_plan_uses_disjoint_held_out_seeds_per_run() -> None:
    plan = episode_plan(["A-v0", "B-v0"], runs=3, episodes=4, videos=2)
    assert len(plan) == 2 * 3 * 4
    assert all(split_of(e.seed) == "val" for e in plan)
    runs = {r: {e.seed for e in plan if e.run == r and e.skill == "A-v0"} for r in range(3)}
    assert all(len(s) == 4 for s in runs.values())
    assert runs[0].isdisjoint(runs[1]) and runs[1].isdisjoint(runs[2])
    # same seeds for every skill (skills mix their own id into the episode RNG)
    assert [e.seed for e in plan if e.skill == "A-v0"] == [
        e.seed for e in plan if e.skill == "B-v0"
    ]
    assert [e.video for e in plan if e.skill == "A-v0"][:5] == [True, True, False, False, False]


def test_plan_on_the_test_split_uses_test_seeds_only() -> None:
    test = episode_plan(["A-v0"], runs=3, episodes=4, split="test")
    val = episode_plan(["A-v0"], runs=3, episodes=4)
    assert {split_of(e.seed) for e in test} == {"test"}
    assert {e.seed for e in test}.isdisjoint(e.seed for e in val)
    assert [e.seed for e in test if e.run == 1] == eval_seeds(1, 4, "test")
    with pytest.raises(ValueError, match="evaluation split must be one of"):
        episode_plan(["A-v0"], 1, 1, split="online")


def test_plan_is_reproducible_and_checked() -> None:
    assert episode_plan(["A-v0"], 2, 3) == episode_plan(["A-v0"], 2, 3)
    with pytest.raises(ValueError, match="runs and episodes must be >= 1"):
        episode_plan(["A-v0"], 0, 3)


def test_work_is_split_by_skill_across_workers() -> None:
    eps = [EpisodeSpec(s, 0, i) for s in ("A", "B") for i in range(5)]
    tasks = _chunks(eps, workers=2)
    assert len(tasks) == 4 and all(len({e.skill for e in t}) == 1 for t in tasks)
    assert sorted(e.seed for t in tasks for e in t) == sorted(e.seed for e in eps)


def _saved_state_mlp(path, n_exec: int) -> str:
    import torch

    from mopa_rl.models import MLPConfig, PolicyConfig, make_policy
    from mopa_rl.models.checkpoint import save_policy
    from mopa_rl.normalization import NormStats

    stats = {
        k: NormStats(torch.zeros(n), torch.ones(n), -torch.ones(n), torch.ones(n))
        for k, n in (("state", 42), ("action", 11))
    }
    cfg = PolicyConfig(architecture="state_mlp", mlp=MLPConfig(width=8, depth=1), n_exec=n_exec)
    save_policy(make_policy(cfg, norm_stats=stats), path)
    return str(path)


def test_policy_settings_name_the_effective_execution(tmp_path) -> None:
    from mopa_rl.eval.protocol import policy_settings
    from mopa_rl.eval.runner import PolicySpec

    ckpt = _saved_state_mlp(tmp_path / "policy", n_exec=3)
    # unset n_exec: the checkpoint's own (3 here, not the library default 2) is recorded
    own = policy_settings(PolicySpec("checkpoint", ckpt, ema=False))
    assert own == {
        "kind": "checkpoint",
        "checkpoint": ckpt,
        "ema": False,
        "n_exec": 3,
        "noise_scale": 1.0,
    }
    given = policy_settings(PolicySpec("checkpoint", ckpt, n_exec=1, noise_scale=0.0))
    assert given["n_exec"] == 1 and given["noise_scale"] == 0.0 and given["ema"] is True
    hybrid = policy_settings(PolicySpec("checkpoint", ckpt, demonstrator_dims=(7,)))
    assert hybrid["demonstrator_dims"] == [7] and hybrid["demonstrator_prob"] == 0.0
    assert policy_settings(PolicySpec("demonstrator")) == {"kind": "demonstrator"}


def test_suite_protocol_records_env_options_and_a_served_checkpoints_server(tmp_path) -> None:
    from mopa_rl.eval.protocol import policy_settings, suite_protocol
    from mopa_rl.eval.runner import PolicySpec
    from mopa_rl.serving import ServerOptions

    ckpt = PolicySpec("checkpoint", _saved_state_mlp(tmp_path / "policy", n_exec=3))
    server = ServerOptions(max_batch_size=4)
    plan = {"runs": 2, "episodes": 5, "max_steps": 50}
    served = suite_protocol(ckpt, **plan, env_kwargs={"robot_mesh_keep": 0.25}, server=server)
    assert served == {
        **plan,
        "split": "val",
        "seeds": "mopa_rl.splits.eval_seeds(run, 5, 'val')",
        "policy": policy_settings(ckpt),
        "env_kwargs": {"robot_mesh_keep": 0.25},
        "inference_server": {
            "max_batch_size": 4,
            "min_batch_size": 1,
            "timeout": 0.002,
            "device": None,
        },
    }
    # a demonstrator is never served, and no env options means no entry
    plain = suite_protocol(PolicySpec("demonstrator"), **plan, server=server)
    assert "inference_server" not in plain and "env_kwargs" not in plain
    routed = suite_protocol(
        {"MiniHAB-Pick": PolicySpec("demonstrator"), "MiniHAB-Place": ckpt}, **plan, server=server
    )
    assert routed["policy"]["kind"] == "routed" and "inference_server" in routed


def test_routes_cover_each_skill_exactly_once() -> None:
    from mopa_rl.eval.protocol import route_skills

    skills = ["MiniHAB-PickApple-v0", "MiniHAB-PickBowl-v0", "MiniHAB-OpenFridge-v0"]
    routes = {"MiniHAB-OpenFridge-v0": "b", "MiniHAB-Pick": "a"}
    assert route_skills(routes, skills) == {
        "MiniHAB-PickApple-v0": "MiniHAB-Pick",
        "MiniHAB-PickBowl-v0": "MiniHAB-Pick",
        "MiniHAB-OpenFridge-v0": "MiniHAB-OpenFridge-v0",
    }
    with pytest.raises(ValueError, match=r"no route covers \['MiniHAB-OpenFridge-v0'\]"):
        route_skills({"MiniHAB-Pick": "a"}, skills)
    with pytest.raises(
        ValueError, match="covered by two route keys: 'MiniHAB-Pick' and 'MiniHAB-PickBowl-v0'"
    ):
        route_skills({**routes, "MiniHAB-PickBowl-v0": "c"}, skills)
    with pytest.raises(ValueError, match="'MiniHAB-Drawer' covers none of the evaluated skills"):
        route_skills({**routes, "MiniHAB-Drawer": "c"}, skills)
    with pytest.raises(ValueError, match="'MiniHAB-Pikc' is neither a MiniHAB suite nor a skill"):
        route_skills({"MiniHAB-Pikc": "a"}, skills)
    # a skill id outside MiniHAB's registry routes by name (MS-HAB env ids)
    assert route_skills({"X-v0": 1}, ["X-v0"]) == {"X-v0": "X-v0"}


@pytest.mark.sim
@pytest.mark.slow  # two worker processes that import the simulator: ~40 s
def test_routed_evaluation_runs_each_skill_with_its_groups_policy(tmp_path) -> None:
    import json

    import torch

    from mopa_rl.eval.protocol import evaluate_suite
    from mopa_rl.eval.runner import PolicySpec, run_episodes
    from mopa_rl.models import load_policy

    skills = ["MiniHAB-OpenDrawer-v0", "MiniHAB-CloseDrawer-v0"]
    torch.manual_seed(0)
    a = _saved_state_mlp(tmp_path / "a", n_exec=2)
    torch.manual_seed(1)  # another policy: the two skills' episodes tell which one acted
    b = _saved_state_mlp(tmp_path / "b", n_exec=2)
    routes = {skills[1]: PolicySpec("checkpoint", b), skills[0]: PolicySpec("checkpoint", a)}
    report, _ = evaluate_suite(
        routes, skills, runs=1, episodes=2, workers=1, max_steps=6, out_dir=tmp_path / "eval"
    )
    rows = [json.loads(x) for x in (tmp_path / "eval" / "episodes.jsonl").read_text().splitlines()]
    assert [r["skill"] for r in rows] == [skills[0]] * 2 + [skills[1]] * 2  # the suite's order
    for skill, own, other in ((skills[0], a, b), (skills[1], b, a)):
        plan = [EpisodeSpec(skill, 0, s) for s in eval_seeds(0, 2)]
        ran = {
            p: [
                (e.seed, e.steps, e.ret)
                for e in run_episodes(plan, load_policy(p).eval(), max_steps=6)
            ]
            for p in (own, other)
        }
        assert ran[own] != ran[other]  # the episodes tell the two policies apart
        assert [(r["seed"], r["steps"], r["ret"]) for r in rows if r["skill"] == skill] == ran[own]
    protocol = json.loads((tmp_path / "eval" / "results.json").read_text())["protocol"]
    assert protocol["policy"]["kind"] == "routed"
    assert {k: v["checkpoint"] for k, v in protocol["policy"]["routes"].items()} == {
        skills[1]: b,
        skills[0]: a,
    }
    assert [s.skill for s in report.skills] == skills
