"""A TorchRL ``EnvBase`` over one ManiSkill3 env (one CPU env, or a batch of GPU envs).

TorchRL's ``GymWrapper`` cannot wrap ManiSkill3 envs: it takes ``num_envs`` as the batch size and
then the specs disagree with the data. :class:`ManiSkillEnv` is a dedicated wrapper instead:

- batch size ``(num_envs,)``; partial resets through TorchRL's ``"_reset"`` mask map to ManiSkill's
  ``reset(options={"env_idx": ...})``;
- observations under TorchRL's VLA schema keys (:mod:`mopa_rl.keys`): the proprioceptive state
  ``(B, D)``, camera images ``uint8 (B, 3, H, W)``, optional depth ``int16 (B, 1, H, W)``, the
  language instruction, ``success``/``fail`` and every other check the task reports in ``info``
  (or exactly a given key set, ``info_keys``, so that different tasks stack in one batched env or
  collector: entries the task does not report hold :data:`INFO_FILLERS`);
- actions are the embodiment's whole-body vector in ``[-1, 1]`` (Fetch: 11-D), expanded to the
  controller's native vector (Fetch: 13-D ``pd_joint_delta_pos`` with the head held still);
- cameras on demand (``render_on_demand=True``): a step whose input says ``"observe_next"`` is
  False (nobody will read the observation it returns, e.g. the chunk executor between replans)
  skips rendering; its images are all zeros. Simulation, rewards and checks are unchanged;
- optionally (``freeze_gc=True``), the cyclic garbage collector skips what existed when the env
  was built: a process with torch, SAPIEN and ManiSkill loaded tracks about 500k objects, and
  with a long rollout stored each full collection scans them all (0.3-0.45 s; at 4000 stored
  steps the collector took 137 us a step, 69 with the option; docs/results.md). :func:`gc.freeze`
  keeps them out of its scans until the last env built with it is closed (:func:`gc.unfreeze`).
  Off by default: cyclic garbage that existed then, or an env dropped without ``close()``, is
  only reclaimed after that;
- every episode has a recorded seed (``"episode_seed"``): ``env.reset(seed=s)`` replays it. Seeds
  come from a generator that :meth:`set_seed` seeds, or from ``reset(seed=...)`` (a keyword, not a
  tensordict entry: TorchRL's batched envs pass the previous step's data into ``reset``, which
  must not replay the finished episode). In a ``ParallelEnv``, pass
  ``reset(list_of_kwargs=[{"seed": s0}, {"seed": s1}, ...])``.
"""

from __future__ import annotations

import gc
import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
import torch
from tensordict import NonTensorData, NonTensorStack, TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, NonTensor, Unbounded
from torchrl.envs import EnvBase

from mopa_rl.embodiment import Embodiment
from mopa_rl.keys import OBSERVE_NEXT_KEY

from .observations import StateComposer, StateLayout, camera_frames

__all__ = ["INFO_FILLERS", "OBS_MODES", "ManiSkillEnv"]

#: mopa-rl observation modes -> ManiSkill obs modes.
OBS_MODES: dict[str, str] = {"state": "state_dict", "rgb": "rgb", "rgbd": "rgb+depth"}
#: The "not applicable" value of an ``("info", k)`` entry the task does not report (``info_keys``),
#: per dtype: a flag that was not checked is ``False``, a quantity that was not measured ``NaN``.
INFO_FILLERS: dict[torch.dtype, bool | float] = {torch.bool: False, torch.float32: float("nan")}
# info entries that are bookkeeping, not task checks.
_INFO_SKIP = frozenset({"elapsed_steps", "reconfigure", "success", "fail"})


class ManiSkillEnv(EnvBase):
    """TorchRL env over an already built ManiSkill3 gym env (see :func:`mopa_rl.envs.make_env`).

    Args:
        gym_env: the env returned by ``gym.make`` (ManiSkill's ``TimeLimitWrapper`` included).
        embodiment: action/observation layout of the robot.
        obs_mode: ``"state"``, ``"rgb"`` or ``"rgbd"`` (must match how ``gym_env`` was made).
        env_id: name used in messages and metadata.
        cameras: cameras to expose (default: the embodiment's).
        instruction: language instruction; a string for all sub-envs, a sequence of ``num_envs``
            strings, or ``None`` to read ``gym_env.unwrapped.instruction``.
        ignore_terminations: end episodes only by truncation (``success``/``fail`` still reported).
        render_on_demand: skip rendering the cameras on steps whose input has ``"observe_next"``
            False (see :data:`mopa_rl.keys.OBSERVE_NEXT_KEY`); their images are zeros.
        freeze_gc: :func:`gc.freeze` the objects alive once the env is built, until the last env
            built with it is closed (see the module docstring); ``False`` (default) leaves the
            garbage collector alone.
        seed_range: ``(low, high)``: episode seeds drawn by the env (``set_seed``) lie in
            ``[low, high)``, e.g. a split of :mod:`mopa_rl.splits` so that online rollouts never
            replay a demonstration or evaluation episode. Default: all of ``[0, 2**31)``.
        info_keys: the ``("info", ...)`` entries (name -> ``torch.bool`` or ``torch.float32``)
            the spec and every output hold, exactly; entries the task does not report are
            :data:`INFO_FILLERS`. Envs of different tasks given the same ``info_keys`` have the
            same specs (e.g. :func:`mopa_rl.envs.minihab.info_keys.info_keys_for`). ``None``:
            the task's own entries. Every entry the task reports must be listed, with its dtype.

    Attributes:
        task_info_keys: the info entries the task itself reports (the others of ``info_keys``
            are fillers): reports use it to tell applicable checks from "not applicable".
        info_keys: the info entries of the spec and outputs, name -> dtype.
    """

    batch_locked = True

    def __init__(
        self,
        gym_env: Any,
        *,
        embodiment: Embodiment,
        obs_mode: str = "rgb",
        env_id: str | None = None,
        cameras: Sequence[str] | None = None,
        instruction: str | Sequence[str] | None = None,
        ignore_terminations: bool = False,
        seed_range: tuple[int, int] | None = None,
        info_keys: Mapping[str, torch.dtype] | None = None,
        render_on_demand: bool = False,
        freeze_gc: bool = False,
    ) -> None:
        if obs_mode not in OBS_MODES:
            raise ValueError(f"obs_mode must be one of {sorted(OBS_MODES)}, got {obs_mode!r}")
        base = gym_env.unwrapped
        num_envs = int(base.num_envs)
        device = torch.device(base.device)
        super().__init__(device=device, batch_size=torch.Size([num_envs]))
        self._env = gym_env
        self._base = base
        self.env_id = (
            env_id or getattr(getattr(base, "spec", None), "id", None) or type(base).__name__
        )
        self.embodiment = embodiment
        self.obs_mode = obs_mode
        self.num_envs = num_envs
        self.ignore_terminations = ignore_terminations
        self.cameras = tuple(cameras if cameras is not None else embodiment.cameras)
        self._check_controller()
        obs_shapes = _space_shapes(base.observation_space)
        self._check_cameras(obs_shapes)
        joint_names = [j.name for j in base.agent.robot.active_joints]
        self._state = StateComposer(obs_shapes, joint_names, embodiment)
        self.max_episode_steps = _max_episode_steps(gym_env)
        self._instruction = self._make_instruction(instruction)
        info = base.get_info()
        reported = {
            k: _info_dtype(v)
            for k, v in info.items()
            if k not in _INFO_SKIP and torch.is_tensor(v) and v.shape == (num_envs,)
        }
        self.task_info_keys: tuple[str, ...] = tuple(reported)
        self.info_keys: dict[str, torch.dtype] = self._checked_info_keys(info_keys, reported)
        # Fillers are built once; every output gets a fresh copy (outputs must not alias).
        self._info_fill = {
            k: torch.full((num_envs, 1), INFO_FILLERS[dtype], dtype=dtype, device=device)
            for k, dtype in self.info_keys.items()
            if k not in reported
        }
        self._has_fail = "fail" in info
        self._no_fail = torch.zeros(num_envs, dtype=torch.bool, device=device)
        # What an output says about the step after it: render, unless the actor says otherwise.
        self._observe_default = torch.ones(num_envs, 1, dtype=torch.bool, device=device)
        self.render_on_demand = render_on_demand and obs_mode != "state"
        self._make_specs(obs_shapes)
        self._seed_rng = np.random.default_rng()
        low, high = seed_range if seed_range is not None else (0, 2**31)
        if not 0 <= low < high <= 2**31:
            raise ValueError(f"seed_range must satisfy 0 <= low < high <= 2**31, got {seed_range}")
        self.seed_range = (int(low), int(high))
        self._episode_seed = torch.zeros(num_envs, dtype=torch.int64)
        self._froze_gc = freeze_gc and _freeze_gc()

    # -- public metadata ----------------------------------------------------------------------
    @property
    def state_layout(self) -> StateLayout:
        """Which slice of ``("observation", "state")`` holds which observation entry."""
        return self._state.layout

    @property
    def instruction(self) -> list[str]:
        """The language instruction of each sub-env."""
        data = self._instruction
        return (
            list(data.tolist()) if isinstance(data, NonTensorStack) else [data.data] * self.num_envs
        )

    @property
    def gym_env(self) -> Any:
        """The wrapped ManiSkill gym env."""
        return self._env

    @property
    def episode_seeds(self) -> list[int]:
        """The seed each sub-env's current episode was reset with (``reset(seed=s)`` replays it)."""
        return [int(s) for s in self._episode_seed]

    def observe(self) -> TensorDictBase:
        """The observation tensordict of the current state, as :meth:`reset` returns one
        (``done`` False; rendered unless the obs mode is ``"state"``), without stepping: e.g.
        after :func:`mopa_rl.envs.sim_state.restore_state` changed the simulator."""
        info = self._base.get_info()
        return self._start_td(self._base.get_obs(info), info)

    def _start_td(self, obs: Mapping[str, Any], info: Mapping[str, Any]) -> TensorDict:
        """The observation tensordict of a state no step led to (a reset, a restore)."""
        zeros = torch.zeros((*self.batch_size, 1), dtype=torch.bool, device=self.device)
        return self._observation_td(
            obs, info, done=zeros, terminated=zeros.clone(), truncated=zeros.clone()
        )

    def render(self) -> torch.Tensor:
        """Frames of the env's render camera ``uint8 (B, H, W, 3)`` (needs ``render_mode``)."""
        frames = self._env.render()
        if frames.ndim == 3:
            frames = frames.unsqueeze(0)
        return frames

    # -- construction helpers -----------------------------------------------------------------
    def _check_controller(self) -> None:
        """The embodiment's native action layout must match the simulator's controller."""
        names = _controller_action_names(self._base.agent)
        if tuple(names) != self.embodiment.robot_action_names:
            raise ValueError(
                f"env {self.env_id!r}: the controller's action entries are {names}, but embodiment "
                f"{self.embodiment.name!r} expects {list(self.embodiment.robot_action_names)} "
                f"(control mode {self.embodiment.control_mode!r})"
            )

    def _check_cameras(self, obs_shapes: Mapping[str, Any]) -> None:
        if self.obs_mode == "state":
            return
        available = sorted(obs_shapes.get("sensor_data", {}))
        missing = [c for c in self.cameras if c not in available]
        if missing:
            raise ValueError(
                f"env {self.env_id!r} has no camera(s) {missing}; available: {available}"
            )

    def _checked_info_keys(
        self, info_keys: Mapping[str, torch.dtype] | None, reported: Mapping[str, torch.dtype]
    ) -> dict[str, torch.dtype]:
        if info_keys is None:
            return dict(reported)
        keys = dict(info_keys)
        for k, dtype in keys.items():
            if dtype not in INFO_FILLERS:
                raise ValueError(
                    f"env {self.env_id!r}: info_keys[{k!r}] must be torch.bool or torch.float32, "
                    f"got {dtype!r}"
                )
        missing = [k for k in reported if k not in keys]
        if missing:
            raise ValueError(
                f"env {self.env_id!r} reports info entries {missing} that info_keys does not list "
                f"(it lists {list(keys)}); add them with their dtypes {[str(reported[k]) for k in missing]}"
            )
        wrong = {k: (str(keys[k]), str(d)) for k, d in reported.items() if keys[k] != d}
        if wrong:
            raise ValueError(
                f"env {self.env_id!r}: info_keys gives other dtypes than the task reports, "
                f"key: (given, reported) {wrong}"
            )
        return keys

    def _make_instruction(
        self, instruction: str | Sequence[str] | None
    ) -> NonTensorData | NonTensorStack:
        if instruction is None:
            instruction = getattr(self._base, "instruction", None) or _default_instruction(
                self.env_id
            )
        if isinstance(instruction, str):
            return NonTensorData(instruction, batch_size=self.batch_size, device=self.device)
        instruction = list(instruction)
        if len(instruction) != self.num_envs:
            raise ValueError(
                f"env {self.env_id!r}: got {len(instruction)} instructions for {self.num_envs} envs"
            )
        return NonTensorStack(*[NonTensorData(s, device=self.device) for s in instruction])

    def _make_specs(self, obs_shapes: Mapping[str, Any]) -> None:
        B = self.batch_size
        obs = Composite(
            state=Unbounded(shape=(*B, self.state_layout.dim), dtype=torch.float32),
            shape=B,
        )
        if self.obs_mode != "state":
            images, depths = Composite(shape=B), Composite(shape=B)
            for cam in self.cameras:
                h, w = obs_shapes["sensor_data"][cam]["rgb"][1:3]
                images[cam] = Bounded(0, 255, shape=(*B, 3, h, w), dtype=torch.uint8)
                if self.obs_mode == "rgbd":
                    depths[cam] = Unbounded(shape=(*B, 1, h, w), dtype=torch.int16)
            obs["image"] = images
            if self.obs_mode == "rgbd":
                obs["depth"] = depths
        flag = Categorical(2, shape=(*B, 1), dtype=torch.bool)
        info_spec = Composite(shape=B)
        for k, dtype in self.info_keys.items():
            info_spec[k] = _info_leaf_spec(dtype, B)
        self.observation_spec = Composite(
            observation=obs,
            language_instruction=NonTensor(shape=B, example_data="pick up the apple"),
            episode_seed=Unbounded(shape=B, dtype=torch.int64),
            success=flag.clone(),
            fail=flag.clone(),
            info=info_spec,
            shape=B,
        )
        self.action_spec = Bounded(
            -1.0, 1.0, shape=(*B, self.embodiment.action_dim), dtype=torch.float32
        )
        self.reward_spec = Unbounded(shape=(*B, 1), dtype=torch.float32)
        self.done_spec = Composite(
            done=flag.clone(), terminated=flag.clone(), truncated=flag.clone(), shape=B
        )
        if self.render_on_demand:  # an input of every step (so batched envs pass it on)
            self.state_spec = Composite({OBSERVE_NEXT_KEY: flag.clone()}, shape=B)

    # -- EnvBase API --------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._seed_rng = np.random.default_rng(seed)

    def _reset(
        self,
        tensordict: TensorDictBase | None = None,
        *,
        seed: int | Sequence[int] | torch.Tensor | None = None,
        reconfigure: bool = False,
        **kwargs: Any,
    ) -> TensorDictBase:
        """Reset the sub-envs flagged by ``"_reset"`` (all when absent).

        Args:
            seed: episode seed(s) for the sub-envs being reset, in order (an int when one is);
                ``None`` draws them from the generator :meth:`set_seed` seeded.
            reconfigure: rebuild the scene even where the task's ``reconfiguration_freq`` would
                not (ManiSkill's ``options["reconfigure"]``).
        """
        env_idx = self._reset_indices(tensordict)
        seeds = self._draw_seeds(seed, env_idx)
        self._episode_seed[env_idx] = seeds
        full = self._episode_seed.tolist()
        options: dict[str, Any] = {}
        if len(env_idx) != self.num_envs:
            options["env_idx"] = env_idx.to(self._base.device)
        if reconfigure:
            options["reconfigure"] = True
        # ManiSkill takes one seed per sub-env; with a partial reset the others keep theirs.
        seed = full[0] if self.num_envs == 1 else full
        obs, info = self._env.reset(seed=seed, options=options)
        return self._start_td(obs, info)

    def _skips_render(self, tensordict: TensorDictBase) -> bool:
        """True when no sub-env will read the next observation (``"observe_next"`` all False)."""
        if not self.render_on_demand:
            return False
        wanted = tensordict.get(OBSERVE_NEXT_KEY, None)
        return wanted is not None and not bool(wanted.any())

    def _step_without_cameras(self, robot_action: torch.Tensor) -> tuple:
        """One ManiSkill step whose observation leaves the sensors out: its obs mode is switched
        to the state's for this call only (ManiSkill renders inside ``get_obs``)."""
        mode = self._base._obs_mode
        self._base._obs_mode = "state_dict"
        try:
            return self._env.step(robot_action)
        finally:
            self._base._obs_mode = mode

    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = self._checked_action(tensordict.get("action", None))
        robot_action = self.embodiment.to_robot_action(action.clamp(-1.0, 1.0))
        step = self._step_without_cameras if self._skips_render(tensordict) else self._env.step
        obs, reward, terminated, truncated, info = step(robot_action)
        B, dev = self.batch_size, self.device
        terminated = _as_flag(terminated, B, dev)
        if self.ignore_terminations:
            terminated = torch.zeros_like(terminated)
        truncated = _as_flag(truncated, B, dev)
        return self._observation_td(
            obs,
            info,
            reward=torch.as_tensor(reward, device=dev, dtype=torch.float32).view(*B, 1),
            terminated=terminated,
            truncated=truncated,
            done=terminated | truncated,
        )

    def close(self, *, raise_if_closed: bool = True) -> None:
        if getattr(self, "_env", None) is not None:
            self._env.close()
        if getattr(self, "_froze_gc", False):
            self._froze_gc = False
            _release_gc()
        super().close(raise_if_closed=raise_if_closed)

    # -- step/reset helpers -------------------------------------------------------------------
    def _reset_indices(self, tensordict: TensorDictBase | None) -> torch.Tensor:
        mask = tensordict.get("_reset", None) if tensordict is not None else None
        if mask is None:
            return torch.arange(self.num_envs)
        return mask.reshape(self.num_envs).nonzero().squeeze(-1).cpu()

    def _draw_seeds(self, seed: Any, env_idx: torch.Tensor) -> torch.Tensor:
        if seed is None:
            return torch.as_tensor(
                self._seed_rng.integers(*self.seed_range, size=len(env_idx)), dtype=torch.int64
            )
        seeds = torch.as_tensor(seed, dtype=torch.int64).reshape(-1).cpu()
        if len(seeds) != len(env_idx):
            raise ValueError(
                f"env {self.env_id!r}: reset(seed=...) got {len(seeds)} seed(s) for {len(env_idx)} "
                "sub-env(s) being reset"
            )
        if (seeds < 0).any() or (seeds >= 2**31).any():
            raise ValueError(f"episode seeds must lie in [0, 2**31), got {seeds.tolist()}")
        return seeds

    def _checked_action(self, action: torch.Tensor | None) -> torch.Tensor:
        """Refuse bad actions before anything reaches the simulator."""
        expected = (*self.batch_size, self.embodiment.action_dim)
        if action is None:
            raise KeyError(f"env {self.env_id!r}: the input tensordict has no 'action' entry")
        if not torch.is_tensor(action):
            raise TypeError(
                f"env {self.env_id!r}: 'action' must be a tensor, got {type(action).__name__}"
            )
        if tuple(action.shape) != expected:
            raise ValueError(
                f"env {self.env_id!r}: 'action' has shape {tuple(action.shape)}, expected {expected} "
                f"(whole-body {self.embodiment.name} action: {list(self.embodiment.action_names)})"
            )
        if not action.is_floating_point():
            raise TypeError(
                f"env {self.env_id!r}: 'action' must be floating point, got {action.dtype}"
            )
        # One reduction finds NaN and inf alike (max propagates NaN): cheaper than isfinite().all().
        if not math.isfinite(float(action.abs().max())):
            bad = (~torch.isfinite(action)).nonzero().tolist()
            raise ValueError(
                f"env {self.env_id!r}: 'action' has NaN/inf at (env, dim) {bad}; the env was not stepped"
            )
        return action.to(device=self.device, dtype=torch.float32)

    def _observation_td(
        self, obs: Mapping[str, Any], info: Mapping[str, Any], **extra: torch.Tensor
    ) -> TensorDict:
        # Hot path (every step): tensors come from ManiSkill with the right batch size and device,
        # and the specs are verified by check_env_specs in the tests, so the unchecked
        # constructor is safe here and several times cheaper than TensorDict(...).
        B, dev = self.batch_size, self.device
        new = TensorDict._new_unsafe
        observation = {"state": self._state(obs).to(dev)}
        if self.obs_mode != "state":
            sensors = obs.get("sensor_data")  # None: a step that skipped rendering
            observation["image"] = new(
                {c: self._frames(sensors, c, "rgb") for c in self.cameras},
                batch_size=B,
                device=dev,
            )
            if self.obs_mode == "rgbd":
                observation["depth"] = new(
                    {c: self._frames(sensors, c, "depth") for c in self.cameras},
                    batch_size=B,
                    device=dev,
                )
        fail = info["fail"] if self._has_fail else self._no_fail
        fill = self._info_fill
        return new(
            {
                "observation": new(observation, batch_size=B, device=dev),
                "episode_seed": self._episode_seed.to(dev, copy=True),
                "success": _as_flag(info["success"], B, dev),
                "fail": _as_flag(fail, B, dev),
                "info": new(
                    {
                        k: _info_leaf(info[k], B, dev) if k not in fill else fill[k].clone()
                        for k in self.info_keys
                    },
                    batch_size=B,
                    device=dev,
                ),
                "language_instruction": self._instruction,
                **extra,
                **(
                    {OBSERVE_NEXT_KEY: self._observe_default.clone()}
                    if self.render_on_demand
                    else {}
                ),
            },
            batch_size=B,
            device=dev,
        )

    def _frames(self, sensors: Mapping[str, Any] | None, cam: str, kind: str) -> torch.Tensor:
        if sensors is not None:
            return camera_frames(sensors, cam, kind).to(self.device)
        spec = self.observation_spec["observation", "image" if kind == "rgb" else "depth", cam]
        return torch.zeros(spec.shape, dtype=spec.dtype, device=self.device)


# -- module helpers ---------------------------------------------------------------------------
_GC_FREEZERS = 0  # open envs of this process built with freeze_gc


def _freeze_gc() -> bool:
    """Move every object alive now out of the cyclic collector's scans (see the module doc)."""
    global _GC_FREEZERS
    gc.freeze()
    _GC_FREEZERS += 1
    return True


def _release_gc() -> None:
    """The last freezing env is closed: its objects (and the rest) go back to the collector."""
    global _GC_FREEZERS
    _GC_FREEZERS = max(_GC_FREEZERS - 1, 0)
    if _GC_FREEZERS == 0:
        gc.unfreeze()


def _space_shapes(space: Any) -> dict[str, Any]:
    """Nested dict of shapes from a (batched) gymnasium Dict space."""
    if hasattr(space, "spaces") and isinstance(space.spaces, Mapping):
        return {k: _space_shapes(v) for k, v in space.spaces.items()}
    return tuple(space.shape)


def _controller_action_names(agent: Any) -> list[str]:
    """Names of the native action entries: joint names where a controller drives one joint per
    entry, ``"<controller>[i]"`` otherwise (mimic grippers, base velocity controllers)."""
    controller = agent.controller
    subs = getattr(controller, "controllers", None) or {
        controller.config.__class__.__name__: controller
    }
    names: list[str] = []
    for cname, sub in subs.items():
        n = int(np.prod(sub.single_action_space.shape))
        joints = [j.name for j in sub.joints]
        names += joints if len(joints) == n else [f"{cname}[{i}]" for i in range(n)]
    return names


def _max_episode_steps(gym_env: Any) -> int | None:
    env = gym_env
    while env is not None:
        steps = getattr(env, "_max_episode_steps", None)
        if steps is not None:
            return int(steps)
        env = getattr(env, "env", None)
    return None


def _default_instruction(env_id: str | None) -> str:
    name = (env_id or "task").split("-v")[0]
    words = "".join(f" {c.lower()}" if c.isupper() else c for c in name).strip()
    return f"complete the task: {words}"


def _as_flag(x: Any, batch_size: torch.Size, device: torch.device) -> torch.Tensor:
    """``(B,)`` flags of any dtype -> bool ``(B, 1)``, a fresh tensor (outputs must not alias)."""
    if torch.is_tensor(x) and x.dtype == torch.bool and x.device == device:
        return x.clone(memory_format=torch.contiguous_format).view(*batch_size, 1)  # one copy
    x = torch.as_tensor(x, device=device)
    return (x if x.dtype == torch.bool else x != 0).reshape(*batch_size, 1).clone()


def _info_dtype(x: torch.Tensor) -> torch.dtype:
    """An info entry is a flag (bool) or a quantity (any other dtype, reported as float32)."""
    return torch.bool if x.dtype == torch.bool else torch.float32


def _info_leaf(x: torch.Tensor, batch_size: torch.Size, device: torch.device) -> torch.Tensor:
    return x.to(device=device, dtype=_info_dtype(x)).reshape(*batch_size, 1)


def _info_leaf_spec(dtype: torch.dtype, batch_size: torch.Size) -> Any:
    if dtype == torch.bool:
        return Categorical(2, shape=(*batch_size, 1), dtype=torch.bool)
    return Unbounded(shape=(*batch_size, 1), dtype=torch.float32)
