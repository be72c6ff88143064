"""Cameras on demand: the chunk executor says which observations it will read, the env renders
only those, and every action, reward and outcome is the same as rendering every step."""

from __future__ import annotations

import pytest
import torch
from torchrl.envs import InitTracker, TransformedEnv
from torchrl.envs.utils import check_env_specs, step_mdp

from mopa_rl.envs import make_env
from mopa_rl.keys import OBSERVE_NEXT_KEY, image_key
from mopa_rl.models import PolicyConfig, make_chunk_executor, make_policy

SKILL = "MiniHAB-PickApple-v0"
STEPS = 13  # an odd count: the last chunk is cut short


def _rollout(env, policy, n_exec: int, seed: int) -> dict[str, list]:
    tenv = TransformedEnv(env, InitTracker())
    act = make_chunk_executor(policy, n_exec)
    policy.set_seed(seed)
    td = tenv.reset(seed=seed)
    out: dict[str, list] = {"action": [], "reward": [], "state": [], "blank": [], "read": []}
    with torch.no_grad():
        for _ in range(STEPS):
            replans = bool(td["is_init"].all()) or int(td.get("counter", torch.zeros(1))) >= n_exec
            out["read"].append(bool(td[image_key("fetch_head")].any()) if replans else None)
            td = act(td)
            td = tenv.step(td)
            nxt = td["next"]
            out["action"].append(td["action"].clone())
            out["reward"].append(float(nxt["reward"]))
            out["state"].append(nxt["observation", "state"].clone())
            out["blank"].append(not bool(nxt[image_key("fetch_head")].any()))
            if bool(nxt["done"].any()):
                break
            td = step_mdp(td)
    return out


@pytest.mark.sim
@pytest.mark.render
@pytest.mark.slow
def test_on_demand_rendering_changes_nothing_the_policy_reads() -> None:
    torch.manual_seed(0)
    policy = make_policy(PolicyConfig()).eval()  # random init: its actions depend on the pixels
    lazy = make_env(SKILL, obs_mode="rgb", sim_backend="cpu", render_on_demand=True)
    eager = make_env(SKILL, obs_mode="rgb", sim_backend="cpu")
    try:
        for n_exec in (1, 2, 4):
            a = _rollout(lazy, policy, n_exec, seed=5)
            b = _rollout(eager, policy, n_exec, seed=5)
            assert len(a["action"]) == len(b["action"]) == STEPS
            for key in ("action", "state"):
                assert all(torch.equal(x, y) for x, y in zip(a[key], b[key], strict=True)), key
            assert a["reward"] == b["reward"]
            # Only the observations nobody reads were skipped: every n_exec-th step renders.
            assert a["blank"] == [(t + 1) % n_exec != 0 for t in range(STEPS)], n_exec
            assert not any(b["blank"]) and all(r is not False for r in a["read"])
        check_env_specs(lazy, seed=0)
    finally:
        lazy.close()
        eager.close()


@pytest.mark.sim
def test_without_the_request_every_step_renders() -> None:
    env = make_env(SKILL, obs_mode="state", sim_backend="cpu", render_on_demand=True)
    try:
        assert not env.render_on_demand  # nothing to skip in state mode
        assert OBSERVE_NEXT_KEY not in env.full_state_spec
    finally:
        env.close()
