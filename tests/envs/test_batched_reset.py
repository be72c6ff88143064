"""Batched (GPU-style) sub-envs: partial resets and per-env seeds.

ManiSkill runs several sub-envs in one process only on a GPU, which the CI machines lack. This test
drives :class:`ManiSkillEnv` with a stand-in that has ManiSkill's batched gym API (``num_envs=4``,
``reset(seed=list, options={"env_idx": ...})``) and records what the wrapper asks of it, so that the
index and seed bookkeeping of the GPU path is checked here; the GPU run itself is in the README.
"""

from __future__ import annotations

from types import SimpleNamespace

import gymnasium as gym
import numpy as np
import torch
from torchrl.envs.utils import check_env_specs

from mopa_rl import keys
from mopa_rl.embodiment import FETCH
from mopa_rl.envs import ManiSkillEnv

N = 4
JOINTS = [
    "root_x_axis_joint",
    "root_y_axis_joint",
    "root_z_rotation_joint",
    *[f"j{i}" for i in range(12)],
]


def _controllers() -> dict:
    def sub(joints: list[str], n: int) -> SimpleNamespace:
        return SimpleNamespace(
            joints=[SimpleNamespace(name=j) for j in joints],
            single_action_space=gym.spaces.Box(-1, 1, (n,)),
        )

    arm = list(FETCH.robot_action_names[:7])
    return {
        "arm": sub(arm, 7),
        "gripper": sub(["l_gripper_finger_joint", "r_gripper_finger_joint"], 1),
        "body": sub(["head_pan_joint", "head_tilt_joint", "torso_lift_joint"], 3),
        "base": sub(JOINTS[:3], 2),
    }


class BatchedStandIn(gym.Env):
    """ManiSkill-like batched env: sub-env i's qpos encodes its episode seed (mod 1000)."""

    def __init__(self) -> None:
        self.num_envs = N
        self.device = torch.device("cpu")
        self.agent = SimpleNamespace(
            robot=SimpleNamespace(active_joints=[SimpleNamespace(name=j) for j in JOINTS]),
            controller=SimpleNamespace(controllers=_controllers()),
        )
        box = lambda *s: gym.spaces.Box(-np.inf, np.inf, (N, *s))  # noqa: E731
        self.observation_space = gym.spaces.Dict(
            {
                "agent": gym.spaces.Dict({"qpos": box(15), "qvel": box(15)}),
                "extra": gym.spaces.Dict({"t": box(1)}),
            }
        )
        self._max_episode_steps = 3
        self.seeds = torch.zeros(N, dtype=torch.int64)
        self.t = torch.zeros(N)
        self.calls: list[tuple] = []

    def get_info(self) -> dict:
        return {"success": self.t >= 2, "fail": torch.zeros(N, dtype=torch.bool)}

    def _obs(self) -> dict:
        qpos = (self.seeds % 1000).float().unsqueeze(-1).expand(N, 15).clone()
        return {
            "agent": {"qpos": qpos, "qvel": torch.zeros(N, 15)},
            "extra": {"t": self.t.unsqueeze(-1).clone()},
        }

    def reset(self, seed=None, options=None):
        idx = (options or {}).get("env_idx", torch.arange(N))
        self.calls.append(("reset", list(seed), idx.tolist()))
        self.seeds[idx] = torch.as_tensor(seed)[idx]
        self.t[idx] = 0
        return self._obs(), self.get_info()

    def step(self, action):
        self.calls.append(("step", tuple(action.shape)))
        self.t += 1
        truncated = self.t >= self._max_episode_steps
        return (
            self._obs(),
            torch.ones(N),
            torch.zeros(N, dtype=torch.bool),
            truncated,
            self.get_info(),
        )


def test_partial_reset_resets_only_flagged_envs_with_fresh_seeds() -> None:
    stand_in = BatchedStandIn()
    env = ManiSkillEnv(
        stand_in, embodiment=FETCH, obs_mode="state", env_id="StandIn-v0", instruction="x"
    )
    env.set_seed(0)
    check_env_specs(env)
    td = env.reset(seed=[10, 11, 12, 13])
    assert td.batch_size == (N,) and td["episode_seed"].tolist() == [10, 11, 12, 13]
    td = env.step(td.set("action", torch.zeros(N, 11)))["next"]
    assert stand_in.calls[-1] == ("step", (N, 13))

    td.set("_reset", torch.tensor([[False], [True], [False], [True]]))
    out = env.reset(td)
    kind, seeds, idx = stand_in.calls[-1]
    assert kind == "reset" and idx == [1, 3]
    assert seeds[0] == 10 and seeds[2] == 12, "sub-envs that keep running keep their seeds"
    assert seeds[1] not in (11,) and seeds[3] not in (13,)
    assert out["episode_seed"].tolist() == [10, seeds[1], 12, seeds[3]]
    # The state (which encodes the seed) of the running sub-envs is untouched.
    assert out[keys.STATE_KEY][:, 0].tolist() == [10.0, seeds[1] % 1000, 12.0, seeds[3] % 1000]

    # Explicit seeds for a partial reset go to the flagged sub-envs, in order.
    td = out.set("_reset", torch.tensor([[True], [False], [False], [False]]))
    out = env.reset(td, seed=42)
    assert out["episode_seed"].tolist()[0] == 42 and stand_in.calls[-1][2] == [0]


def test_rollout_auto_resets_each_sub_env_at_its_time_limit() -> None:
    stand_in = BatchedStandIn()
    env = ManiSkillEnv(
        stand_in, embodiment=FETCH, obs_mode="state", env_id="StandIn-v0", instruction="x"
    )
    env.set_seed(1)
    roll = env.rollout(7, break_when_any_done=False)
    assert roll.batch_size == (N, 7)
    assert roll["next", "truncated"][:, :, 0].sum(1).tolist() == [2] * N
    assert roll["next", "success"].dtype == torch.bool
    seeds = roll["episode_seed"]
    assert all(seeds[i].unique().numel() == 3 for i in range(N)), "a new seed per episode"
