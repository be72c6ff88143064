"""The MiniHAB task base: Fetch in the primitive kitchen, MS-HAB's observations and checks.

Observation layout is MS-HAB's: ``agent/qpos`` and ``agent/qvel`` without Fetch's three virtual base
joints (12 each), ``extra/{tcp_pose_wrt_base (7), obj_pose_wrt_base (7), goal_pos_wrt_base (3),
is_grasped (1)}``, cameras ``fetch_head``/``fetch_hand`` (128x128, from the Fetch agent). As in
MS-HAB, Pick skills have no goal position (zeros); Place skills give the goal. Open/Close skills
(the drawer, the fridge door) give the handle's pose as the object pose and, as MS-HAB does for
articulations, the handle's position as the goal position.

Randomization is a function of the episode seed. With one env per process (the CPU backend) the
scene is rebuilt on every reset (``reconfiguration_freq=1``), so sizes and colours are redrawn
too and ``reset(seed=s)`` replays the episode exactly. That costs about 0.03 s per reset in state
mode and 0.1 s with cameras (0.005 s / 0.08 s without rebuilding; see :meth:`MiniHABEnv._clear`).
With batched GPU envs (``reconfiguration_freq=0``) each sub-env keeps the sizes and colours drawn
when it was built and only placements are redrawn per episode.
"""

from __future__ import annotations

import contextlib
import gc
import zlib
from collections.abc import Callable, Iterator
from typing import Any, ClassVar
from unittest import mock

import mani_skill.envs.sapien_env as sapien_env
import numpy as np
import sapien
import torch
from mani_skill.agents.robots import Fetch
from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.structs import Actor, Pose
from mani_skill.utils.structs.pose import vectorize_pose
from mani_skill.utils.structs.types import GPUMemoryConfig, SimConfig

from . import checks as C
from .episode import ARM_NOISE_JOINTS, EpisodeLayout, sample_furniture_layout, sample_layout
from .furniture import CLOSE_FRAC
from .furniture_target import FurnitureTarget
from .grasps import grasp_in_gripper, held_finger_opening
from .objects import ObjectSet, sample_objects
from .scene import build_goal_marker, build_kitchen, build_objects
from .suites import SkillSpec

__all__ = ["MiniHABEnv"]

_FINGERS = ("l_gripper_finger_link", "r_gripper_finger_link")
# is_grasped also needs the object this close to the gripper (metres from the tcp to its origin;
# for a handle, to its grasp point: the door's bar is long, the fingers may hold it anywhere).
_GRASP_REACH = {"apple": 0.06, "bowl": 0.16, "drawer": 0.16, "fridge": 0.3}
# Below this height an object has fallen to the floor (every receptacle top is higher).
_FLOOR_Z = 0.3
_FORCE_LIMITS = {"pick": C.PICK, "place": C.PLACE, "open": C.OPEN, "close": C.CLOSE}
_ARTICULATED = ("open", "close")
# A full garbage collection on every this many scene rebuilds (see MiniHABEnv._clear).
_FULL_GC_EVERY = 20


class _YoungGenerationGC:
    """Stands in for the ``gc`` module inside ManiSkill's ``_clear``: generations 0 and 1 only."""

    @staticmethod
    def collect(generation: int = 2) -> int:
        return gc.collect(min(generation, 1))


class MiniHABEnv(BaseEnv):
    """Base of the MiniHAB skill envs; subclasses set :attr:`skill`.

    Args:
        robot_uids: only ``"fetch"``.
        reconfiguration_freq: rebuild the scene every N resets (default 1 for one env, else 0).
    """

    SUPPORTED_ROBOTS: ClassVar[list[str]] = ["fetch"]
    agent: Fetch
    skill: ClassVar[SkillSpec]
    #: Read each pose once per step/reset for its info, observation and reward (see
    #: :meth:`_read`; the values are bit-equal). ``False``: every read afresh (benchmarks).
    read_once: bool = True

    def __init__(
        self,
        *args: Any,
        robot_uids: str = "fetch",
        reconfiguration_freq: int | None = None,
        num_envs: int = 1,
        **kwargs: Any,
    ) -> None:
        if reconfiguration_freq is None:
            reconfiguration_freq = 1 if num_envs == 1 else 0
        self._layouts: list[EpisodeLayout | None] = [None] * num_envs
        self._object_sets: list[ObjectSet] = []
        self._clears, self._closing = 0, False
        self._in_transition, self._state_memo = False, None
        self._grasp_override: torch.Tensor | None = None
        super().__init__(
            *args,
            robot_uids=robot_uids,
            reconfiguration_freq=reconfiguration_freq,
            num_envs=num_envs,
            **kwargs,
        )

    # -- metadata ---------------------------------------------------------------------------
    @property
    def instruction(self) -> str:
        """The skill's language instruction (read by :class:`mopa_rl.envs.ManiSkillEnv`)."""
        return self.skill.instruction

    @property
    def articulated(self) -> bool:
        """Whether the skill opens or closes a piece of furniture (else it picks or places)."""
        return self.skill.verb in _ARTICULATED

    @property
    def target(self) -> Actor:
        """Pick/Place: the skill's object actor (batched over sub-envs)."""
        if self.articulated:
            raise AttributeError(
                f"{self.skill.env_id} moves the {self.skill.obj}: use furniture / target_pose()"
            )
        return self.objs[self.skill.obj]

    @property
    def furniture(self) -> FurnitureTarget:
        """Open/Close: the drawer or fridge door the skill works on."""
        if not self.articulated:
            raise AttributeError(f"{self.skill.env_id} has no articulated target")
        return self._furniture

    def target_pose(self) -> Pose:
        """World pose of what the skill manipulates: the object, or the handle ``(B, 7)``."""
        return self._read(
            "target", lambda: self.furniture.handle_pose() if self.articulated else self.target.pose
        )

    @property
    def object_sets(self) -> list[ObjectSet]:
        """Sizes and colours of each sub-env's objects."""
        return self._object_sets

    @property
    def layouts(self) -> list[EpisodeLayout | None]:
        """Each sub-env's current episode layout (start pose, placements, goal)."""
        return self._layouts

    # -- configuration ----------------------------------------------------------------------
    @property
    def _default_sim_config(self) -> SimConfig:
        return SimConfig(
            spacing=12,
            gpu_memory_config=GPUMemoryConfig(
                max_rigid_contact_count=2**21, max_rigid_patch_count=2**19
            ),
        )

    @property
    def _default_sensor_configs(self) -> list[CameraConfig]:
        return []  # the Fetch agent brings fetch_head and fetch_hand

    @property
    def _default_human_render_camera_configs(self) -> CameraConfig:
        # Follows the robot (mounted on the torso) like MS-HAB's, from the left, over the workspace.
        pose = sapien_utils.look_at([-0.1, 1.3, 0.9], [0.55, 0.0, -0.05])
        return CameraConfig(
            "render_camera", pose, 256, 256, 1.6, 0.01, 20, mount=self.agent.torso_lift_link
        )

    # -- building ---------------------------------------------------------------------------
    def _sub_env_rngs(self, salt: int, idx: list[int]) -> dict[int, np.random.Generator]:
        """A generator per sub-env in ``idx`` from ManiSkill's episode RNG (seeded by the episode
        seed). The skill's id is mixed in so that equal seeds give unrelated episodes across
        skills; ``salt`` separates the draws at build time from those at episode start."""
        skill = zlib.crc32(self.skill.env_id.encode())
        return {
            i: np.random.default_rng(
                [int(self._batched_episode_rng[i].randint(2**31)), salt, skill]
            )
            for i in idx
        }

    def _clear(self) -> None:
        """ManiSkill's ``_clear`` runs a full ``gc.collect()`` on each scene rebuild: about 0.2 s in
        a process that holds torch and torchrl, 80% of a reset with ``reconfiguration_freq=1``.
        On the CPU backend a young-generation collection instead, and a full one every
        :data:`_FULL_GC_EVERY` rebuilds, bound the garbage (measured: a reset 0.23 -> 0.04 s in
        state mode, 0.34 -> 0.10 s with cameras; peak RSS +8 MB / +48 MB over 100 resets). GPU
        backends and ``close()`` keep the full collection (it releases GPU memory)."""
        self._clears += 1
        on_cpu = self.backend.sim_backend == "physx_cpu" and self.backend.render_backend in (
            "sapien_cpu",
            "none",
        )
        if self._closing or not on_cpu or self._clears % _FULL_GC_EVERY == 0:
            super()._clear()
            return
        with mock.patch.object(sapien_env, "gc", _YoungGenerationGC):
            super()._clear()

    def close(self) -> None:
        self._closing = True
        super().close()

    def _load_agent(self, options: dict) -> None:
        super()._load_agent(options, sapien.Pose(p=[0.0, 0.0, 0.0]))

    def _load_scene(self, options: dict) -> None:
        rngs = self._sub_env_rngs(salt=1, idx=list(range(self.num_envs)))
        self.kitchen = build_kitchen(self.scene, rngs[0])
        self._object_sets = [sample_objects(rngs[i]) for i in range(self.num_envs)]
        self.objs = build_objects(self, self._object_sets)
        if self.articulated:
            self._furniture = FurnitureTarget.of(self.kitchen, self.skill.obj)
        self.goal_marker = build_goal_marker(self.scene, "goal", 0.03, (0.1, 0.9, 0.2, 0.6))
        self._hidden_objects.append(self.goal_marker)
        self.goal_pos = torch.zeros(self.num_envs, 3, device=self.device)
        self._start_fraction = torch.zeros(self.num_envs, device=self.device)
        self._initially_grasped = torch.zeros(self.num_envs, dtype=torch.bool, device=self.device)

    def _load_lighting(self, options: dict) -> None:
        self.scene.set_ambient_light([0.35, 0.35, 0.33])
        self.scene.add_directional_light(
            [0.3, 0.4, -1], [1.0, 0.97, 0.9], shadow=self.enable_shadow
        )
        self.scene.add_directional_light([-0.5, -0.2, -1], [0.5, 0.5, 0.55])

    def _after_reconfigure(self, options: dict) -> None:
        self._force_links = [
            link.name for link in self.agent.robot.get_links() if link.name not in _FINGERS
        ]
        self.robot_cumulative_force = torch.zeros(self.num_envs, device=self.device)
        self._force_step = torch.zeros(self.num_envs, dtype=torch.int32, device=self.device)

    # -- episodes ---------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict) -> None:
        idx = env_idx.tolist()
        rngs = self._sub_env_rngs(salt=2, idx=idx)
        sample = sample_furniture_layout if self.articulated else sample_layout
        for i in idx:
            self._layouts[i] = sample(
                rngs[i], self.skill.verb, self.skill.obj, self._object_sets[i]
            )
        layouts = [self._layouts[i] for i in idx]
        with torch.device(self.device):
            self._place_robot(layouts)
            self._place_objects(layouts)
            self._set_furniture(env_idx, layouts)
            goals = [lay.goal if lay.goal is not None else np.zeros(3) for lay in layouts]
            self.goal_pos[env_idx] = torch.tensor(np.stack(goals), dtype=torch.float32)
            # Shown in third-person renders only; only Place has a goal, others hide it.
            marker = self.goal_pos[env_idx].clone()
            if self.skill.verb != "place":
                marker[:, 2] = -1.0
            self.goal_marker.set_pose(Pose.create_from_pq(p=marker))
            if self.skill.verb == "place":
                self._put_object_in_gripper(env_idx)
                self.target.set_linear_velocity(torch.zeros(len(idx), 3))
                self.target.set_angular_velocity(torch.zeros(len(idx), 3))
            self._initially_grasped[env_idx] = self.skill.verb == "place"
            self.robot_cumulative_force[env_idx] = 0.0
            self._force_step[env_idx] = 0

    def _place_robot(self, layouts: list[EpisodeLayout]) -> None:
        qpos = torch.tensor(Fetch.keyframes["rest"].qpos, dtype=torch.float32).repeat(
            len(layouts), 1
        )
        qpos[:, :3] = torch.tensor(np.stack([lay.robot for lay in layouts]), dtype=torch.float32)
        noise = torch.tensor(np.stack([lay.arm_noise for lay in layouts]), dtype=torch.float32)
        qpos[:, list(ARM_NOISE_JOINTS)] += noise  # MS-HAB's jitter about rest
        # Wrist flex rests 0.08 rad below its upper limit: keep the jittered pose inside.
        limits = self.agent.robot.get_qlimits()[0].to(qpos.device)
        qpos = torch.maximum(torch.minimum(qpos, limits[:, 1]), limits[:, 0])
        self.agent.robot.set_pose(sapien.Pose())
        self.agent.robot.set_qpos(qpos)
        self.agent.robot.set_qvel(torch.zeros_like(qpos))

    def _place_objects(self, layouts: list[EpisodeLayout]) -> None:
        """Objects resting on furniture (Place's held object goes into the gripper instead)."""
        for name, actor in self.objs.items():
            if name not in layouts[0].objects:  # same skill in every sub-env: absent in all
                continue
            poses = [lay.objects[name] for lay in layouts]
            p = [pose.xyz.tolist() for pose in poses]
            q = [[np.cos(pose.yaw / 2), 0.0, 0.0, np.sin(pose.yaw / 2)] for pose in poses]
            actor.set_pose(Pose.create_from_pq(p=torch.tensor(p), q=torch.tensor(q)))
            actor.set_linear_velocity(torch.zeros(len(layouts), 3))
            actor.set_angular_velocity(torch.zeros(len(layouts), 3))

    def _set_furniture(self, env_idx: torch.Tensor, layouts: list[EpisodeLayout]) -> None:
        """Drawer and fridge door closed, except the skill's target at the layout's joint position."""
        n = len(layouts)
        for art in (self.kitchen.counter, self.kitchen.fridge):
            art.set_qpos(torch.zeros(n, art.max_dof))
            art.set_qvel(torch.zeros(n, art.max_dof))
        if self.articulated:
            q = torch.tensor([lay.joint for lay in layouts], dtype=torch.float32)
            self.furniture.set_qpos(env_idx, q)
            self._start_fraction[env_idx] = C.joint_fraction(
                q, self.furniture.limits()[env_idx]
            ).to(self._start_fraction.dtype)

    def _put_object_in_gripper(self, env_idx: torch.Tensor) -> None:
        """Place: the object as a top-down Pick leaves it, fingers closed on it, arm at rest."""
        if self.gpu_sim_enabled:  # link poses must reflect the qpos just set
            self.scene._gpu_apply_all()
            self.scene.px.gpu_update_articulation_kinematics()
            self.scene._gpu_fetch_all()
        idx = env_idx.tolist()
        rel = [grasp_in_gripper(self.skill.obj, self._object_sets[i]) for i in idx]
        rel_pose = Pose.create_from_pq(
            p=torch.tensor(np.stack([r[0] for r in rel]), dtype=torch.float32),
            q=torch.tensor(np.stack([r[1] for r in rel]), dtype=torch.float32),
        )
        tcp = Pose.create(self.agent.tcp.pose.raw_pose[env_idx])
        self.target.set_pose(tcp * rel_pose)
        qpos = self.agent.robot.get_qpos()[env_idx].clone()
        opening = [held_finger_opening(self.skill.obj, self._object_sets[i]) for i in idx]
        qpos[:, -2:] = torch.tensor(opening, dtype=qpos.dtype).unsqueeze(1)
        self.agent.robot.set_qpos(qpos)

    # -- episode state beyond the physics (mopa_rl.envs.sim_state) ---------------------------
    def get_episode_state(self) -> dict[str, torch.Tensor]:
        """What a restored state needs besides ManiSkill's ``get_state_dict()``: the running
        contact force and its step counter, and the grasp check ``(B,)`` (it reads contacts,
        which a restored simulator does not have until its next step)."""
        return {
            "robot_cumulative_force": self.robot_cumulative_force.clone(),
            "force_step": self._force_step.clone(),
            "is_grasped": self.is_grasped().clone(),
        }

    def set_episode_state(self, state: dict[str, torch.Tensor]) -> None:
        """Sets :meth:`get_episode_state`'s entries; the grasp check reports the saved value
        until the next step simulates contacts again."""
        self.robot_cumulative_force[:] = state["robot_cumulative_force"]
        self._force_step[:] = state["force_step"]
        self._grasp_override = state["is_grasped"].to(torch.bool).clone()

    # -- one read of each pose per transition ------------------------------------------------
    def step(self, action: Any) -> tuple:
        self._grasp_override = None  # this step simulates the contacts again
        with self._transition():
            return super().step(action)

    def reset(self, seed: Any = None, options: dict | None = None) -> tuple:
        self._grasp_override = None
        with self._transition():
            return super().reset(seed=seed, options=options)

    def get_info(self) -> dict:
        # Inside step()/reset(), get_info() is the first read of the state the transition ends
        # in (after the physics, after the episode's placement); get_obs() and get_reward()
        # follow on that same state, so from here on each pose is read once.
        self._state_memo = {} if self._in_transition else None
        return super().get_info()

    @contextlib.contextmanager
    def _transition(self) -> Iterator[None]:
        self._in_transition, self._state_memo = True, None
        try:
            yield
        finally:
            self._in_transition, self._state_memo = False, None

    def _read(self, name: str, compute: Callable[[], Any]) -> Any:
        """``compute()``, once per transition while its info, observation and reward are built.

        They read the same poses several times (the gripper's in the checks, the observation and
        the reward), and each read is a few dozen tiny torch ops of ManiSkill's batched pose
        maths; the three together are about half of a state-mode step (reading once: 1.1-1.4x a
        step, docs/results.md). Outside a step or reset (a demonstrator, a test, code that moves
        things between steps) every call computes afresh.
        """
        memo = self._state_memo
        if memo is None or not self.read_once:
            return compute()
        if name not in memo:
            memo[name] = compute()
        return memo[name]

    def _base_pose(self) -> Pose:
        return self._read("base", lambda: self.agent.base_link.pose)

    def _tcp_link_pose(self) -> Pose:
        return self._read("tcp_link", lambda: self.agent.tcp.pose)

    def _tcp_pos(self) -> torch.Tensor:
        """The fingers' midpoint ``(B, 3)`` (Fetch's ``tcp_pose.p``)."""
        return self._read("tcp_pos", lambda: self.agent.tcp_pose.p)

    # -- evaluation -------------------------------------------------------------------------
    def _robot_force(self) -> torch.Tensor:
        """Per-step contact force on the robot (fingers excluded), and its running sum ``(B,)``.

        Counted once per control step: ``get_info`` also runs at reset, when the contacts are
        still the previous episode's.
        """
        force = self.agent.robot.get_net_contact_forces(self._force_links).norm(dim=-1).sum(dim=-1)
        steps = self.elapsed_steps.to(self._force_step.dtype)
        new = steps > self._force_step
        self.robot_cumulative_force += torch.where(new, force, torch.zeros_like(force))
        self._force_step = torch.maximum(self._force_step, steps)
        return torch.where(steps > 0, force, torch.zeros_like(force))

    def is_grasped(self) -> torch.Tensor:
        """``(B,)``: fingers hold the skill's object or handle (MS-HAB's 30 degree contact test), it
        is near the gripper, and at step 0 the episode's initial state decides (stale contacts), as
        the saved value does in a restored state before its first step."""
        if self._grasp_override is not None:
            return self._grasp_override
        body = self.furniture.link if self.articulated else self.target
        contacts = self.agent.is_grasping(body, max_angle=C.PICK.grasp_max_angle)
        near = (
            torch.linalg.norm(self.target_pose().p - self._tcp_link_pose().p, dim=1)
            < _GRASP_REACH[self.skill.obj]
        )
        fresh = self.elapsed_steps > 0
        return torch.where(fresh, contacts & near, self._initially_grasped)

    def ee_rest_world_pos(self) -> torch.Tensor:
        """MS-HAB's end-effector resting position in the world ``(B, 3)``."""

        def compute() -> torch.Tensor:
            rest = Pose.create_from_pq(p=torch.tensor(C.EE_REST_POS_WRT_BASE, device=self.device))
            return (self._base_pose() * rest).p

        return self._read("ee_rest", compute)

    def evaluate(self) -> dict[str, torch.Tensor]:
        force = self._robot_force()
        robot = self.agent.robot
        args = dict(
            is_grasped=self.is_grasped(),
            tcp_pos=self._tcp_pos(),
            ee_rest_pos=self.ee_rest_world_pos(),
            qpos=robot.get_qpos(),
            qvel=robot.get_qvel(),
            cumulative_force=self.robot_cumulative_force,
            cfg=_FORCE_LIMITS[self.skill.verb],
        )
        if self.articulated:
            info = self._articulation_checks(args)
            info["fail"] = ~info["cumulative_force_within_limit"]
        else:
            obj_pos = self.target_pose().p
            if self.skill.verb == "pick":
                info = C.pick_checks(**args)
            else:
                info = C.place_checks(obj_pos=obj_pos, goal_pos=self.goal_pos, **args)
            info["obj_dropped"] = obj_pos[:, 2] < _FLOOR_Z
            info["fail"] = ~info["cumulative_force_within_limit"] | info["obj_dropped"]
        info["robot_force"] = force
        info["robot_cumulative_force"] = self.robot_cumulative_force.clone()
        return info

    def _articulation_checks(self, args: dict[str, Any]) -> dict[str, torch.Tensor]:
        """MS-HAB's Open/Close checks on the target joint, plus the joint's position for logs."""
        f = self.furniture
        q = f.qpos()
        fraction = C.joint_fraction(q, f.limits())
        threshold = f.spec.open_frac if self.skill.verb == "open" else CLOSE_FRAC
        info = C.articulation_checks(self.skill.verb, fraction, threshold, **args)
        info["articulation_qpos"] = q
        info["articulation_fraction"] = fraction
        return info

    # -- observations -----------------------------------------------------------------------
    def _get_obs_agent(self) -> dict[str, torch.Tensor]:
        obs = super()._get_obs_agent()
        # MS-HAB drops the virtual base joints (x, y, yaw): a real Fetch does not report them.
        obs["qpos"] = obs["qpos"][..., 3:]
        obs["qvel"] = obs["qvel"][..., 3:]
        return obs

    def _get_obs_extra(self, info: dict) -> dict[str, torch.Tensor]:
        base_inv = self._base_pose().inv()
        goal = torch.zeros(self.num_envs, 3, device=self.device)
        obj = base_inv * self.target_pose()
        if self.skill.verb == "place":
            goal = (base_inv * Pose.create_from_pq(p=self.goal_pos)).p
        elif self.articulated:  # MS-HAB's Open/Close goal: the handle's position
            goal = obj.p
        return {
            "tcp_pose_wrt_base": vectorize_pose(base_inv * self._tcp_link_pose()),
            "obj_pose_wrt_base": vectorize_pose(obj),
            "goal_pos_wrt_base": goal,
            "is_grasped": info["is_grasped"],
        }

    # -- reward -----------------------------------------------------------------------------
    def compute_dense_reward(self, obs: Any, action: torch.Tensor, info: dict) -> torch.Tensor:
        """Staged reward in [0, 5] (see :mod:`.checks`)."""
        common = dict(
            base_xy=self._base_pose().p[:, :2],
            obj_pos=self.target_pose().p,
            tcp_pos=self._tcp_pos(),
            ee_rest_pos=self.ee_rest_world_pos(),
        )
        if self.articulated:
            return self._articulation_reward(info, common)
        if self.skill.verb == "pick":
            return C.pick_reward(info, **common)
        return C.place_reward(info, goal_pos=self.goal_pos, **common)

    def _articulation_reward(self, info: dict, common: dict[str, torch.Tensor]) -> torch.Tensor:
        f0 = self._start_fraction
        if self.skill.verb == "open":
            target = self.furniture.spec.open_frac
            progress = (info["articulation_fraction"] - f0) / (target - f0)
            key = "articulation_open"
        else:
            progress = (f0 - info["articulation_fraction"]) / (f0 - CLOSE_FRAC).clamp(min=1e-6)
            key = "articulation_closed"
        common["handle_pos"] = common.pop("obj_pos")
        return C.articulation_reward(info, key, progress, **common)

    def compute_normalized_dense_reward(
        self, obs: Any, action: torch.Tensor, info: dict
    ) -> torch.Tensor:
        """:meth:`compute_dense_reward` scaled to [0, 1] (1 exactly on success)."""
        return self.compute_dense_reward(obs, action, info) / 5.0
