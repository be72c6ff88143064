"""PPO fine-tuning of a flow policy on MiniHAB: the job behind ``scripts/rl.py``.

Per iteration ``k = 1..K``: collect ``decisions_per_iteration`` decisions with the noisy chain
actor in TorchRL collector workers (weights pushed with ``update_policy_weights_``), compute GAE
at the decision level, run ``epochs`` of minibatch ``FlowPPOLoss`` steps (the first
``critic_warmup`` iterations train only the critic), and every ``eval_every`` iterations save the
policy (``OUT/iter_k/policy``, a policy folder: the fine-tuned velocity field, sampled without
the chain noise as any flow policy is) and evaluate it on the **validation** seeds. Iteration 0
is the imitation start. The best evaluated iteration is kept as ``OUT/best``
(:mod:`mopa_rl.online.best`: success, then return).

``OUT/state.json`` records every finished iteration (collection statistics, losses, seconds per
phase, evaluations) and ``OUT/rl_state_<k>.pt`` the actor, critic and optimizer after it, both
written atomically (the train state first, so the recorded iteration's always exists): a killed
run restarted with the same ``out=`` continues after its last finished iteration. ``env_steps``
counts ``n_exec`` per decision (chunks an episode's end cut short count whole). ``OUT/curve.png`` plots success against environment steps.
"""

from __future__ import annotations

import copy
import json
import math
import os
import shutil
import time
from dataclasses import asdict
from pathlib import Path
from typing import Any

import torch
from omegaconf import OmegaConf
from tensordict import TensorDict
from tqdm.auto import tqdm

from mopa_rl.checkpoints import load_trained_policy, resolve
from mopa_rl.eval.protocol import evaluate_suite, suite_skills
from mopa_rl.eval.runner import PolicySpec
from mopa_rl.online.best import BEST_LINK, best_index, keep_best, prune_kept, score
from mopa_rl.online.state import write_json

from .actor import FlowNoiseActor
from .chain import NOISE_MODES, ChainNoise
from .collect import batch_stats, make_rl_collector
from .config import RLConfig
from .env import REWARDS
from .loss import FlowPPOLoss
from .ppo import compute_advantage, make_gae, ppo_update
from .report import plot_rl_curve
from .value import StateValue

__all__ = ["RLRun", "run_rl"]

STATE_FILE = "state.json"
TRAIN_STATE = "rl_state_{:04d}.pt"
"""After iteration k: the actor, critic, optimizer; the previous one is removed once the
iteration is recorded, so the recorded iteration's file always exists."""


def _check(cfg: RLConfig) -> None:
    if cfg.reward not in REWARDS:
        raise ValueError(f"reward must be one of {list(REWARDS)}, got {cfg.reward!r}")
    if cfg.noise not in NOISE_MODES:
        raise ValueError(f"noise must be one of {list(NOISE_MODES)}, got {cfg.noise!r}")
    for name in ("iterations", "decisions_per_iteration", "epochs", "minibatch_size", "eval_every"):
        if getattr(cfg, name) < 1:
            raise ValueError(f"{name} must be >= 1, got {getattr(cfg, name)}")
    if not 0 < cfg.gamma <= 1 or not 0 <= cfg.lmbda <= 1:
        raise ValueError(
            f"expected 0 < gamma <= 1 and 0 <= lmbda <= 1, got {cfg.gamma}, {cfg.lmbda}"
        )


class RLRun:
    """The models, optimizer, collector and bookkeeping of one RL fine-tuning run."""

    def __init__(self, cfg: RLConfig) -> None:
        _check(cfg)
        self.cfg = cfg
        self.skills = list(suite_skills(cfg.suite))
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.state = self._load_state()
        start = Path(self.state["checkpoint"])
        self.policy = load_trained_policy(start, ema=True, device=cfg.device).train()
        perception = getattr(self.policy, "perception", None)
        if perception is not None and not cfg.train_perception:
            perception.requires_grad_(False)
        pol = self.policy
        self.noise = ChainNoise(
            pol.cfg.state_dim,
            pol.chunk_size,
            pol.embodiment.action_dim,
            mode=cfg.noise,
            sigma_init=cfg.sigma_init,
            sigma_min=cfg.sigma_min,
            sigma_max=cfg.sigma_max,
        ).to(pol.device)
        self.actor = FlowNoiseActor(pol, self.noise, cfg.n_exec, cfg.log_prob)
        instructions = _instructions(self.skills) if len(self.skills) > 1 else []
        self.critic = StateValue(pol.state_normalizer, instructions).to(pol.device)
        reference = copy.deepcopy(self.actor) if cfg.kl_coeff > 0 else None
        self.loss = FlowPPOLoss(
            self.actor,
            self.critic,
            reference=reference,
            kl_coeff=cfg.kl_coeff,
            clip_epsilon=cfg.clip_epsilon,
            normalize_advantage=True,
            critic_coeff=0.5,
            loss_critic_type="l2",
        )
        self.gae = make_gae(self.critic, cfg.gamma**self.actor.n_exec, cfg.lmbda)
        groups = [
            {"params": _trainable(pol), "lr": cfg.lr},
            {"params": list(self.noise.parameters()), "lr": cfg.noise_lr},
            {"params": list(self.critic.parameters()), "lr": cfg.critic_lr},
        ]
        self.optimizer = torch.optim.Adam([g for g in groups if g["params"]])
        self.generator = torch.Generator().manual_seed(cfg.seed)
        if self.state["finished"]:
            self._load_train_state()
        self.acting: FlowNoiseActor | None = None
        self.logger = None
        if cfg.logger:
            from torchrl.record.loggers import get_logger

            self.logger = get_logger(cfg.logger, str(self.out / "logs"), "rl")

    # -- the loop ---------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        cfg = self.cfg
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        torch.manual_seed(cfg.seed * 7919 + self.state["finished"])
        if not self.state["iterations"]:
            record = {"iteration": 0, "env_steps": 0, "decisions": 0}
            record.update(self._evaluate(0))
            self._record(record)
            self._log(record)
        collector = None
        bar = tqdm(
            total=cfg.iterations,
            initial=self.state["finished"],
            desc="rl",
            unit="it",
            disable=not cfg.progress,
        )
        try:
            for k in range(self.state["finished"] + 1, cfg.iterations + 1):
                if collector is None:
                    collector, batches = self._make_collector()
                record = self._iteration(k, collector, batches)
                if k % cfg.eval_every == 0 or k == cfg.iterations:
                    record.update(self._evaluate(k))
                self.state["finished"] = k
                self._save_train_state(k)
                self._record(record)
                _remove_older_train_states(self.out, k)
                self._log(record)
                bar.update(1)
                bar.set_postfix(
                    success=f"{record['episode_success']:.2f}",
                    kl=f"{record['losses'].get('kl_approx', 0.0):.3f}",
                )
        finally:
            bar.close()
            if collector is not None:
                collector.shutdown()
        summary = self._summary()
        plot_rl_curve(summary, self.out / "curve.png")
        return summary

    def _iteration(self, k: int, collector: Any, batches: Any) -> dict[str, Any]:
        cfg = self.cfg
        self._push_weights(collector)
        t0 = time.perf_counter()
        try:
            data = next(batches)
        except RuntimeError as err:
            raise RuntimeError(
                f"RL iteration {k}: a rollout worker failed (its traceback is printed above); "
                f"rerun with the same out= to resume after iteration {k - 1}: {err}"
            ) from err
        t1 = time.perf_counter()
        data = data.to(self.policy.device)
        compute_advantage(data, self.gae)
        if not cfg.train_perception:  # the encoder is frozen: encode each decision once
            self.actor.cache_encoding(data)
        losses = ppo_update(
            data,
            self.loss,
            self.optimizer,
            epochs=cfg.epochs,
            minibatch_size=cfg.minibatch_size,
            max_grad_norm=cfg.max_grad_norm,
            target_kl=cfg.target_kl,
            critic_only=k <= cfg.critic_warmup,
            generator=self.generator,
        )
        t2 = time.perf_counter()
        stats = batch_stats(data)
        steps = self.state["env_steps"] + int(stats["decisions"]) * self.actor.n_exec
        self.state["env_steps"] = steps
        return {
            "iteration": k,
            **stats,
            "env_steps": steps,
            "critic_only": k <= cfg.critic_warmup,
            "losses": losses,
            "seconds": {"collect": t1 - t0, "update": t2 - t1},
        }

    def _log(self, record: dict[str, Any]) -> None:
        """The iteration's scalars, at its environment step count."""
        if self.logger is None:
            return
        step = int(record["env_steps"])
        scalars = {
            f"rl/{k}": record[k] for k in ("episode_success", "reward_per_decision") if k in record
        }
        scalars.update({f"loss/{k}": v for k, v in record.get("losses", {}).items()})
        scalars.update({f"seconds/{k}": v for k, v in record.get("seconds", {}).items()})
        if "eval" in record:
            scalars["eval/success_mean"] = record["eval"]["mean"]
            for skill, row in record["eval"]["skills"].items():
                scalars[f"eval/{skill}"] = row["mean"]
        for name, value in scalars.items():
            if value == value:  # NaN (no finished episode in the batch) is left out
                self.logger.log_scalar(name, float(value), step=step)

    # -- collection -------------------------------------------------------------------------
    def _make_collector(self) -> tuple[Any, Any]:
        cfg = self.cfg
        # The workers act with a copy that changes only when weights are pushed.
        self.acting = copy.deepcopy(self.actor).eval()
        obs_mode = "rgb" if self.policy.cameras else "state"
        collector = make_rl_collector(
            self.skills,
            self.acting,
            decisions=cfg.decisions_per_iteration,
            obs_mode=obs_mode,
            gamma=cfg.gamma,
            reward=cfg.reward,
            success_bonus=cfg.success_bonus,
            max_steps=cfg.max_steps,
            seed=cfg.seed * 7919 + 1000 * self.state["finished"],
            kind=cfg.collector,
            workers=cfg.workers,
            workers_per_skill=cfg.workers_per_skill,
            robot_mesh_keep=cfg.robot_mesh_keep,
            ray_address=cfg.ray_address,
        )
        return collector, iter(collector)

    def _push_weights(self, collector: Any) -> None:
        assert self.acting is not None
        self.acting.load_state_dict(self.actor.state_dict(), strict=True)
        collector.update_policy_weights_(TensorDict.from_module(self.acting))

    # -- evaluation and the best iteration ---------------------------------------------------
    def _evaluate(self, k: int) -> dict[str, Any]:
        cfg = self.cfg
        folder = self.out / f"iter_{k}" / "policy"
        tmp = folder.with_name(".policy.tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.parent.mkdir(parents=True, exist_ok=True)
        self.policy.save(tmp)
        shutil.rmtree(folder, ignore_errors=True)
        tmp.rename(folder)
        t0 = time.perf_counter()
        report, _ = evaluate_suite(
            PolicySpec("checkpoint", str(folder)),
            self.skills,
            runs=cfg.eval_runs,
            episodes=cfg.eval_episodes,
            workers=cfg.eval_workers,
            max_steps=cfg.max_steps,
            out_dir=self.out / f"iter_{k}",
            name=f"iter_{k}",
            env_kwargs=(
                None if cfg.robot_mesh_keep is None else {"robot_mesh_keep": cfg.robot_mesh_keep}
            ),
            split="val",
        )
        seconds = time.perf_counter() - t0
        print(f"[rl] iteration {k} evaluation (val): suite mean {report.mean:.1f}%", flush=True)
        return {"eval": report.to_dict(), "checkpoint": str(folder), "eval_seconds": seconds}

    def _record(self, record: dict[str, Any]) -> None:
        """Add a finished iteration, keep the best evaluated one as ``OUT/best``, save the state."""
        self.state["iterations"].append(record)
        evaluated = [r for r in self.state["iterations"] if "eval" in r]
        best = evaluated[best_index(evaluated)]
        kept = keep_best(self.out, best["iteration"], Path(best["checkpoint"]))
        success, ret = score(best["eval"])
        self.state["best"] = {
            "iteration": best["iteration"],
            "checkpoint": str(kept),
            "mean": success,
            "mean_return": ret if math.isfinite(ret) else None,
        }
        write_json(self.out / STATE_FILE, self.state)
        write_json(self.out / "summary.json", self._summary())
        prune_kept(self.out, best["iteration"])

    def _summary(self) -> dict[str, Any]:
        rows = self.state["iterations"]
        evaluated = [
            {"iteration": r["iteration"], "env_steps": r["env_steps"], **r["eval"]}
            for r in rows
            if "eval" in r
        ]
        seconds = {
            phase: sum(r.get("seconds", {}).get(phase, 0.0) for r in rows)
            for phase in ("collect", "update")
        }
        seconds["eval"] = sum(r.get("eval_seconds", 0.0) for r in rows)
        return {
            "config": asdict(self.cfg),
            "iterations": evaluated,
            "training": [
                {k: r[k] for k in ("iteration", "env_steps", "episode_success") if k in r}
                for r in rows
                if r["iteration"] > 0
            ],
            "env_steps": self.state["env_steps"],
            "seconds": seconds,
            "best": {**self.state["best"], "link": str(self.out / BEST_LINK)},
        }

    # -- persistence ------------------------------------------------------------------------
    def _load_state(self) -> dict[str, Any]:
        path = self.out / STATE_FILE
        if path.is_file():
            state = json.loads(path.read_text())
            if state["checkpoint_arg"] != self.cfg.checkpoint:
                raise ValueError(
                    f"{self.out} continues an RL run from {state['checkpoint_arg']}, not "
                    f"checkpoint={self.cfg.checkpoint}; choose another out="
                )
            return state
        return {
            "checkpoint": str(resolve(self.cfg.checkpoint)),
            "checkpoint_arg": self.cfg.checkpoint,
            "finished": 0,
            "env_steps": 0,
            "iterations": [],
            "best": None,
        }

    def _save_train_state(self, k: int) -> None:
        path = self.out / TRAIN_STATE.format(k)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(
            {
                "iteration": k,
                "actor": self.actor.state_dict(),
                "critic": self.critic.state_dict(),
                "optimizer": self.optimizer.state_dict(),
                "generator": self.generator.get_state(),
            },
            tmp,
        )
        os.replace(tmp, path)

    def _load_train_state(self) -> None:
        path = self.out / TRAIN_STATE.format(self.state["finished"])
        if not path.is_file():
            raise FileNotFoundError(
                f"{self.out / STATE_FILE} records {self.state['finished']} finished iterations "
                f"but {path} is missing; choose another out= to start afresh"
            )
        saved = torch.load(path, map_location=self.policy.device, weights_only=False)
        self.actor.load_state_dict(saved["actor"])
        self.critic.load_state_dict(saved["critic"])
        self.optimizer.load_state_dict(saved["optimizer"])
        self.generator.set_state(saved["generator"])


def _remove_older_train_states(out: Path, k: int) -> None:
    """Remove the train states of iterations before ``k`` and a killed run's later one."""
    for path in out.glob("rl_state_*.pt"):
        if path.name != TRAIN_STATE.format(k):
            path.unlink(missing_ok=True)


def _trainable(policy: torch.nn.Module) -> list[torch.nn.Parameter]:
    return [p for p in policy.parameters() if p.requires_grad]


def _instructions(skills: list[str]) -> list[str]:
    from mopa_rl.envs.minihab import SKILLS

    missing = [s for s in skills if s not in SKILLS]
    if missing:
        raise ValueError(f"RL runs on MiniHAB skills; unknown: {missing}")
    return [SKILLS[s].instruction for s in skills]


def run_rl(cfg: RLConfig | Any) -> dict[str, Any]:
    """Run (or resume) RL fine-tuning as configured; returns ``OUT/summary.json``'s content."""
    if not isinstance(cfg, RLConfig):
        cfg = OmegaConf.to_object(cfg)
    return RLRun(cfg).run()
