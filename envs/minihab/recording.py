"""Record one demonstrator episode of a MiniHAB env in the MS-HAB / ManiSkill trajectory layout.

:func:`record_episode` returns the arguments of
:meth:`mopa_rl.data.MSHABTrajectoryWriter.add_episode`: ``obs`` with ``T + 1`` frames of
``agent/{qpos,qvel}`` (12-D, as MS-HAB stores them), ``extra/{tcp_pose_wrt_base,
obj_pose_wrt_base, goal_pos_wrt_base, is_grasped}``, ``sensor_param/<cam>/{extrinsic_cv,
cam2world_gl, intrinsic_cv}`` and ``sensor_data/<cam>/rgb`` (``uint8 (T+1, H, W, 3)``, plus
``depth`` ``int16 (T+1, H, W, 1)`` in rgbd mode), the native ``actions (T, 13)``, the
``terminated/truncated/success/fail (T,)`` flags, the ``rewards (T,)`` and the simulator's
``env_states`` of every frame (``get_state_dict()``: what ManiSkill's ``replay_trajectory`` sets). With :class:`~.noise.DemoNoise` (DART) the
executed action is the demonstrator's plus noise, ``actions`` stay the demonstrator's clean labels
and the executed ones are kept under ``executed_actions (T, 13)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from tensordict import TensorDictBase

from mopa_rl import keys
from mopa_rl.embodiment import FETCH

from ..maniskill_env import OBS_MODES, ManiSkillEnv
from ..registration import gym_env_id
from .noise import DemoNoise
from .suites import MAX_EPISODE_STEPS, SKILLS

__all__ = ["EpisodeRecord", "env_info", "make_recording_env", "record_episode"]

_FLAGS = ("terminated", "truncated", "success", "fail")


@dataclass
class EpisodeRecord:
    """One recorded episode: ``writer_kwargs`` for ``add_episode`` and its outcome."""

    seed: int
    success: bool
    steps: int
    writer_kwargs: dict[str, Any]
    noisy: bool = False


def env_info(
    env_id: str,
    obs_mode: str = "rgb",
    render_backend: str = "cpu",
    image_size: int | None = None,
    robot_mesh_keep: float | None = None,
) -> dict[str, Any]:
    """The json ``env_info`` of a MiniHAB trajectory file (ManiSkill's keys).

    ``env_kwargs`` are exactly what :func:`make_recording_env` passes to ``gym.make``, so
    ``gym.make(env_id, **env_kwargs)`` then ``reset(seed=episode_seed)`` replays an episode; the
    ``env_id`` is ``"mopa_rl.envs.registration:<id>"``, which ``gym.make`` finds from a process that
    never imported mopa_rl, such as ManiSkill's ``replay_trajectory``
    (:mod:`mopa_rl.envs.registration`). With ``robot_mesh_keep``, recorded beside them, the
    recorded images came from decimated robot meshes: ``make_env(..., robot_mesh_keep=...)``
    renders them again; the states are the same.
    """
    skill = SKILLS[env_id]
    kwargs: dict[str, Any] = {
        "robot_uids": "fetch",
        "control_mode": FETCH.control_mode,
        "obs_mode": OBS_MODES[obs_mode],
        "sim_backend": "cpu",
        "render_backend": render_backend,
        "reward_mode": "normalized_dense",
    }
    if image_size is not None:
        kwargs["sensor_configs"] = {"width": int(image_size), "height": int(image_size)}
    info = {
        "env_id": gym_env_id(env_id),
        "env_kwargs": kwargs,
        "max_episode_steps": MAX_EPISODE_STEPS,
        "instruction": skill.instruction,
    }
    if robot_mesh_keep is not None:
        info["robot_mesh_keep"] = float(robot_mesh_keep)
    return info


def make_recording_env(
    env_id: str,
    obs_mode: str = "rgb",
    render_backend: str = "cpu",
    image_size: int | None = None,
    robot_mesh_keep: float | None = None,
) -> ManiSkillEnv:
    """The env whose episodes :func:`env_info` describes (CPU simulation, one env)."""
    from ..factory import make_env

    return make_env(
        env_id,
        obs_mode=obs_mode,
        sim_backend="cpu",
        render_backend=render_backend,
        reward_mode="normalized_dense",
        image_size=image_size,
        robot_mesh_keep=robot_mesh_keep if obs_mode != "state" else None,
    )


def _numpy(x: torch.Tensor) -> np.ndarray:
    return x.detach().cpu().numpy()


def _frame(env: ManiSkillEnv, td: TensorDictBase) -> dict[str, Any]:
    """The nested MS-HAB observation of sub-env 0 from a tensordict of ``env``."""
    state = td[keys.STATE_KEY][0]
    layout = env.state_layout
    obs: dict[str, Any] = {"agent": {}, "extra": {}}
    for field in layout.fields:
        group, name = field.name.split("/")
        value = _numpy(state[field.start : field.stop])
        if name == "is_grasped":
            value = value[0] > 0.5  # MS-HAB stores the grasp flag as a bool per frame
        obs[group][name] = value
    params = env.gym_env.unwrapped.get_sensor_params()
    if env.obs_mode != "state":
        obs["sensor_param"] = {
            cam: {k: _numpy(v[0]) for k, v in params[cam].items()} for cam in env.cameras
        }
        obs["sensor_data"] = {}
        for cam in env.cameras:
            data = {"rgb": _numpy(td[keys.image_key(cam)][0].permute(1, 2, 0))}
            if env.obs_mode == "rgbd":
                data["depth"] = _numpy(td[keys.depth_key(cam)][0].permute(1, 2, 0))
            obs["sensor_data"][cam] = data
    return obs


def _env_state(env: ManiSkillEnv) -> dict[str, Any]:
    """Sub-env 0's simulator state, nested as ManiSkill's ``get_state_dict()`` (actors,
    articulations) with ``(D,)`` arrays."""

    def first(tree: Any) -> Any:
        if isinstance(tree, dict):
            return {k: first(v) for k, v in tree.items()}
        return _numpy(tree[0])

    return first(env.gym_env.unwrapped.get_state_dict())


def _stack(frames: list[Any]) -> Any:
    """List of equally nested dicts of arrays -> one nested dict of stacked arrays."""
    if isinstance(frames[0], dict):
        return {k: _stack([f[k] for f in frames]) for k in frames[0]}
    return np.stack(frames)


def record_episode(
    env: ManiSkillEnv, demonstrator: Any, seed: int, noise: DemoNoise | None = None
) -> EpisodeRecord:
    """Run ``demonstrator`` in ``env`` (one sub-env) from ``reset(seed=seed)`` until the episode
    ends.

    With ``noise`` (and an episode its schedule noises), each executed action is the
    demonstrator's plus noise; the recorded label is the demonstrator's own action for the state it
    was in.
    """
    if env.num_envs != 1:
        raise ValueError(f"record_episode records one env, got num_envs={env.num_envs}")
    stream = noise.for_episode(seed) if noise is not None else None
    td = env.reset(seed=seed)
    frames, actions, executed = [_frame(env, td)], [], []
    states, rewards = [_env_state(env)], []
    flags: dict[str, list[bool]] = {k: [] for k in _FLAGS}
    native = env.embodiment.to_robot_action
    while True:
        td = demonstrator(td)
        label = td["action"].clamp(-1, 1)
        actions.append(_numpy(native(label)[0]))
        if stream is not None:
            act = torch.from_numpy(stream.perturb(len(executed), _numpy(label)))
            td.set("action", act)
            executed.append(_numpy(native(act)[0]))
        td = env.step(td)["next"]
        frames.append(_frame(env, td))
        states.append(_env_state(env))
        rewards.append(float(td["reward"][0, 0]))
        for k in _FLAGS:
            flags[k].append(bool(td[k][0, 0]))
        if bool(td["done"][0, 0]):
            break
    kwargs = {
        "obs": _stack(frames),
        "actions": np.stack(actions).astype(np.float32),
        **{k: np.asarray(v, dtype=bool) for k, v in flags.items()},
        "env_states": _stack(states),
        "rewards": np.asarray(rewards, dtype=np.float32),
    }
    if stream is not None:
        kwargs["step_data"] = {"executed_actions": np.stack(executed).astype(np.float32)}
    return EpisodeRecord(
        seed=seed,
        success=flags["success"][-1],
        steps=len(actions),
        writer_kwargs=kwargs,
        noisy=stream is not None,
    )
