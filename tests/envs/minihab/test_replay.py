"""MiniHAB demo files replay with ManiSkill's own ``replay_trajectory``, in processes that never
imported mopa_rl: the env ids are found by name, and the replayed simulator states match ours."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import h5py
import numpy as np
import pytest

from mopa_rl.envs import default_asset_dir
from mopa_rl.envs.minihab.demo_generation import DemoJob, generate_demos
from mopa_rl.envs.registration import plain_env_id

pytestmark = pytest.mark.sim

SKILL = "MiniHAB-CloseDrawer-v0"
REPO = Path(__file__).resolve().parents[3]


def _run(args: list[str], timeout: int = 120) -> str:
    env = {**os.environ, "MS_ASSET_DIR": str(default_asset_dir()), "OMP_NUM_THREADS": "1"}
    proc = subprocess.run(
        [sys.executable, *args], cwd=REPO, env=env, capture_output=True, text=True, timeout=timeout
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return proc.stdout


def _fresh_process(code: str) -> str:
    """Run ``code`` after importing only gymnasium and mani_skill (and checking mopa_rl is not)."""
    prelude = """
        import sys
        import gymnasium as gym
        import mani_skill.envs
        assert not any(m.startswith("mopa_rl") for m in sys.modules)
        kwargs = dict(obs_mode="state", sim_backend="cpu", render_backend="cpu")
    """
    return _run(["-c", textwrap.dedent(prelude) + textwrap.dedent(code)])


def _states(group: h5py.Group) -> dict[str, np.ndarray]:
    out: dict[str, np.ndarray] = {}

    def visit(key: str, obj: h5py.HLObject) -> None:  # a non-None return would stop the visit
        if isinstance(obj, h5py.Dataset):
            out[key] = obj[()]

    group.visititems(visit)
    return out


@pytest.mark.slow  # about 30 s: a demo, then a fresh process that imports ManiSkill and replays it
def test_replay_trajectory_replays_a_demo_to_the_recorded_states(tmp_path: Path) -> None:
    job = DemoJob((SKILL,), 1, seed=0, out=tmp_path, obs_mode="state", progress=False)
    generate_demos(job)
    path = tmp_path / f"{SKILL}.h5"
    # The real tool, by actions (not --use-env-states): it re-simulates from the episode seed.
    tool = ["-m", "mani_skill.trajectory.replay_trajectory", "--traj-path", str(path)]
    _run([*tool, "--save-traj", "--allow-failure", "--record-rewards"])
    (replayed,) = [p for p in tmp_path.glob(f"{SKILL}.*.h5") if p != path]
    with h5py.File(path, "r") as ours, h5py.File(replayed, "r") as theirs:
        want, got = _states(ours["traj_0/env_states"]), _states(theirs["traj_0/env_states"])
        assert set(got) == set(want) and "articulations/fetch" in want
        t = ours["traj_0/actions"].shape[0]
        for key, value in want.items():
            assert value.shape[0] == t + 1
            np.testing.assert_allclose(got[key], value, atol=1e-4, err_msg=key)
        np.testing.assert_allclose(
            theirs["traj_0/rewards"][()], ours["traj_0/rewards"][()], atol=1e-4
        )
        assert bool(theirs["traj_0/success"][-1]) and bool(ours["traj_0/success"][-1])


def test_env_ids_resolve_without_importing_mopa_rl() -> None:
    # gymnasium 1.x: the "module:id" form that MiniHAB files record
    out = _fresh_process(
        """
        env = gym.make("mopa_rl.envs.registration:MiniHAB-PickApple-v0", **kwargs)
        env.reset(seed=0)
        print(env.unwrapped.spec.id, env.action_space.shape)
        """
    )
    assert "MiniHAB-PickApple-v0" in out and "(13,)" in out
    assert plain_env_id("mopa_rl.envs.registration:MiniHAB-PickApple-v0") == "MiniHAB-PickApple-v0"


def test_gymnasium_entry_point_registers_the_plain_ids() -> None:
    # What gymnasium < 1.0 did on import (1.x no longer loads the group): call each entry point.
    out = _fresh_process(
        """
        from importlib.metadata import entry_points
        assert "MiniHAB-PickApple-v0" not in gym.registry
        (plugin,) = [p for p in entry_points(group="gymnasium.envs") if p.module.startswith("mopa_rl")]
        assert plugin.name == "__root__"  # no namespace: the ids stay as they are
        plugin.load()()
        env = gym.make("MiniHAB-PickApple-v0", **kwargs)
        env.reset(seed=0)
        print(sorted(k for k in gym.registry if k.startswith("MiniHAB-")))
        """
    )
    assert "'MiniHAB-CloseDrawer-v0'" in out and "'MiniHAB-PickApple-v0'" in out
