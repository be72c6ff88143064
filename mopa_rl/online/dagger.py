"""DAgger (and success-filtered self-imitation) on MiniHAB, on the imitation run's own pieces.

Each iteration ``k = 1..K``:

1. roll out the mixture policy (the demonstrator with probability ``beta_k``, the learner
   otherwise; the learner executes 2 of 4 actions, then replans) in TorchRL collector workers,
   whose weights were pushed from the learner with ``collector.update_policy_weights_``;
2. stage what was collected to ``OUT/iter_k/rollouts`` (atomically), then append it to the
   memory-mapped replay buffer: every visited state with the demonstrator's label
   (``labels="demonstrator"``; ``"demonstrator_chunk"``: with its whole next-H-step chunk), or the successful episodes with their own actions (``labels="self"``);
3. train ``train_steps`` more steps on demos + appended episodes (:func:`mopa_rl.train.loop.fit`),
   checkpoint (``OUT/train/checkpoints``);
4. evaluate with the paper's protocol on the same held-out seeds every iteration
   (``OUT/iter_k/results.json``); ``OUT/iter_0`` is the imitation starting point;
5. keep the best iteration so far (:mod:`.best`: macro-mean success, ties by mean return) as
   ``OUT/best``; with ``patience=P`` stop once ``P`` iterations in a row brought no new best.

``OUT/state.json`` records the finished iterations; a killed run resumes after the last of them and
loses at most the iteration in progress (its appended rows are rolled back by rebuilding the append
folder from the staged rollouts of the finished iterations; the best iteration is recomputed from
the recorded ones and ``OUT/best`` repaired to match).
"""

from __future__ import annotations

import copy
import json
import shutil
import time
from collections.abc import Iterator
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from omegaconf import MISSING, OmegaConf
from tensordict import TensorDict

from mopa_rl.checkpoints import CHECKPOINTS, checkpoint_meta, latest_checkpoint, resolve, run_config
from mopa_rl.deprecation import renamed
from mopa_rl.eval.protocol import evaluate_suite, suite_skills
from mopa_rl.eval.runner import PolicySpec
from mopa_rl.models import make_chunk_executor
from mopa_rl.train.builders import make_logger
from mopa_rl.train.config import TrainConfig
from mopa_rl.train.distributed import init_distributed, shutdown
from mopa_rl.train.loop import fit, run_meta
from mopa_rl.train.run import TrainingRun
from mopa_rl.train.schedule import WarmupCosine

from .best import BEST_LINK, best_index, keep_best, patience_exhausted, prune_kept, score
from .collection import make_collector, split_trajectories
from .mixture import MixturePolicy
from .rollouts import LABELS, load_rollouts, skill_of, stage_rollouts
from .state import BestRecord, DaggerState, IterationRecord, write_json

__all__ = ["DaggerConfig", "beta_at", "run_dagger"]


@dataclass
class DaggerConfig:
    checkpoint: str = MISSING
    """Imitation run folder (its newest checkpoint) or a checkpoint folder."""
    out: str = MISSING
    suite: str = "MiniHAB-SetTable"
    """Suite or single env id."""
    iterations: int = 3
    episodes_per_skill: int = 4
    """Rollouts per skill and iteration (at least: collection stops once every skill has this
    many, and keeps what the other workers finished meanwhile)."""
    beta0: float = 1.0
    """The demonstrator's probability of acting in iteration 1 (Ross et al.: beta_1 = 1) ..."""
    beta_decay: float = 0.5
    """... multiplied by this each further iteration: beta_k = beta0 * decay^(k-1)."""
    coach: bool = False
    """Label with the coaching demonstrator: a base that stops up to 12 cm to the side of the
    stand pose counts as standing (the exact demonstrator backs up and re-enters, a manoeuvre the
    demos never show). Also acts for the demonstrator's share of the mixture."""
    labels: str = "demonstrator"
    """demonstrator (DAgger: every visited state, the demonstrator's one-step action; a training
    chunk is then the labels of the states the learner visited next) | demonstrator_chunk (every
    visited state with the demonstrator's own next H actions from it, played out in a twin env
    restored to that state: chunks some demonstrator did produce; about 0.08 s more per frame on
    one core) | self (successful episodes, own actions). ``expert``, the old spelling of
    ``demonstrator``, still works (with a warning)."""
    train_steps: int = 300
    """Optimizer steps per iteration."""
    appended_fraction: float = 0.5
    """Share of each fine-tuning batch drawn from the appended (online) rows, the rest from the
    demos (0: all rows alike, as in Ross et al.; with a few thousand online states among tens of
    thousands of demo rows that samples them a few percent of the time)."""
    lr: float | None = None
    """Peak learning rate of the fine-tuning (null: the rate the imitation run had reached at the
    checkpoint, i.e. its schedule is continued rather than restarted at its peak). The fine-tuning
    also continues the checkpoint's AdamW moments and EMA weights."""
    warmup_steps: int = 20
    continue_optimizer: bool = True
    """Start the fine-tuning from the checkpoint's AdamW moments (false: fresh moments, whose
    first updates are about lr per parameter whatever the gradient)."""
    continue_ema: bool = True
    """Start the EMA from the checkpoint's EMA weights (false: from its training weights)."""
    workers_per_skill: int = 1
    """Env slots per skill (simulations of that skill running side by side)."""
    workers: int | None = None
    """Collector worker processes; the slots (skills x workers_per_skill) are dealt to them round
    robin and a worker with several plays them in turn, episode by episode. null: one per CPU
    core this process may use (os.sched_getaffinity), at most one per slot (collector=ray: one
    per slot)."""
    patience: int = 0
    """Early stop: end the run once this many iterations in a row brought no new best held-out
    score (0: off, run every iteration)."""
    collector: str = "sync"
    """sync (MultiSyncCollector) | async (MultiAsyncCollector) | single (this process) | ray
    (RayCollector)."""
    ray_address: str | None = None
    """collector=ray: an existing Ray cluster ("auto", "HOST:6379"); null: a local one."""
    frames_per_batch: int = 50
    """Frames a worker steps between hand-offs to the collector (episodes longer than this are
    joined from several hand-offs; smaller: finer-grained polling, more overhead)."""
    eval_runs: int = 1
    eval_episodes: int = 5
    eval_workers: int = 1
    max_steps: int = 200
    robot_mesh_keep: float | None = None
    """Collect and evaluate with the robot rendered from decimated meshes (0.25: about 2x
    cheaper cameras; :mod:`mopa_rl.envs.robot_lod`); null: the original meshes."""
    seed: int = 0
    data_dir: str | None = None
    """Demo folder (null: the imitation run's ``data.dir``)."""
    device: str = "cpu"
    progress: bool = True


def beta_at(cfg: DaggerConfig, k: int) -> float:
    """The demonstrator's probability of acting in iteration ``k`` (1-based)."""
    return float(min(1.0, max(0.0, cfg.beta0 * cfg.beta_decay ** (k - 1))))


def _lr_scale_at(tc: Any, step: int) -> float:
    """The imitation schedule's multiplier at ``step`` (``tc`` still holds the imitation run's
    warmup, length and floor)."""
    o = tc.optim
    return WarmupCosine(o.warmup_steps, tc.train.steps, o.min_lr_ratio)(step)


def _train_config(cfg: DaggerConfig, ckpt: Path, out: Path) -> Any:
    """The imitation run's config, retargeted at the DAgger run (append folder, step budget)."""
    meta = checkpoint_meta(ckpt)
    base = OmegaConf.merge(OmegaConf.structured(TrainConfig), run_config(ckpt))
    tc: TrainConfig = OmegaConf.to_object(base)
    scale = _lr_scale_at(tc, int(meta.get("step", tc.train.steps)))
    tc.out, tc.resume, tc.suite = str(out / "train"), True, cfg.suite
    if cfg.data_dir is not None:
        tc.data.dir, tc.data.paths = cfg.data_dir, []
    tc.data.append_dir = str(out / "appended")
    tc.data.appended_fraction = cfg.appended_fraction
    tc.train.steps = cfg.iterations * cfg.train_steps
    tc.train.checkpoint_every = cfg.train_steps
    tc.train.device, tc.train.progress = cfg.device, cfg.progress
    tc.train.keep_last = max(tc.train.keep_last, 1)
    tc.eval.every = 0
    if cfg.lr is not None:
        tc.optim.lr = cfg.lr
    else:
        tc.optim.lr *= scale
        if tc.optim.backbone_lr is not None:
            tc.optim.backbone_lr *= scale
    tc.optim.warmup_steps = min(cfg.warmup_steps, max(tc.train.steps - 1, 0))
    return tc


class DaggerRun:
    """Holds the training run, the collector and the bookkeeping of one DAgger run."""

    def __init__(self, cfg: DaggerConfig) -> None:
        if cfg.labels == "expert":  # the demonstrators' old name
            renamed("labels=expert", "labels=demonstrator")
            cfg.labels = "demonstrator"
        if cfg.labels not in LABELS:
            raise ValueError(f"labels must be one of {list(LABELS)}, got {cfg.labels!r}")
        if cfg.iterations < 1 or cfg.episodes_per_skill < 1 or cfg.train_steps < 1:
            raise ValueError(
                "iterations, episodes_per_skill and train_steps must be >= 1, got "
                f"{cfg.iterations}, {cfg.episodes_per_skill}, {cfg.train_steps}"
            )
        self.cfg = cfg
        self.skills = list(suite_skills(cfg.suite))
        self.out = Path(cfg.out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.state_path = self.out / "state.json"
        self.state = self._load_state()
        # Set when the append folder had to be rolled back: the finished iterations' rollouts
        # are appended again before training resumes.
        self.rebuild = False
        # The acting copy of the learner (the workers' policy), its mixture wrapper and the
        # collector's trajectory iterator: made with the collector, once per run.
        self.acting_policy: Any = None
        self.actor: MixturePolicy | None = None
        self.batches: Iterator[Any] | None = None

    # -- the loop ---------------------------------------------------------------------------
    def run(self) -> dict[str, Any]:
        """Evaluate the start (iteration 0), then per iteration: collect -> append -> fit ->
        evaluate -> keep the best; resumes after the last finished iteration."""
        cfg = self.cfg
        start = Path(self.state.checkpoint)
        tc = _train_config(cfg, start, self.out)
        self._sync_append_folder(tc)
        ctx = init_distributed(cfg.device)
        collector = None
        try:
            run = self._training_run(tc, ctx, start)
            meta = {**run_meta(tc, ctx), "dagger": asdict(cfg)}
            logger = make_logger(tc, Path(tc.out), run.logger_state)
            if not self.state.iterations:
                start_eval = self._evaluate(start, 0)
                self._record(IterationRecord(0, None, {}, start_eval, checkpoint=str(start)))
            else:
                self._record()  # repairs OUT/best after a kill between keeping and recording
            for k in range(self.state.finished + 1, cfg.iterations + 1):
                if patience_exhausted(self.state.records(), cfg.patience):
                    self._stop_early(k)
                    break
                if collector is None:
                    collector = self._make_collector(run)
                beta = beta_at(cfg, k)
                trajectories, seconds = self._collect(k, run, collector, beta)
                appended = self._stage_and_append(k, run, trajectories, beta, seconds)
                stats = fit(run, k * cfg.train_steps, logger, meta)
                saved = run.save(meta) or latest_checkpoint(Path(tc.out))
                record = IterationRecord(
                    iteration=k,
                    beta=beta,
                    collected=_collected(trajectories, appended, seconds, self.skills),
                    eval=self._evaluate(saved, k),
                    checkpoint=str(saved),
                    train={"steps": run.step, "final_loss": stats.final_loss},
                )
                self.state.finished = k
                self._record(record)
        finally:
            if collector is not None:
                collector.shutdown()
            shutdown(ctx)
        return json.loads((self.out / "summary.json").read_text())

    def _training_run(self, tc: Any, ctx: Any, start: Path) -> TrainingRun:
        """The fine-tuning run: from the imitation checkpoint, or from the last finished
        iteration's checkpoint when resuming (a later one may exist if the run was killed
        between saving it and recording the iteration)."""
        train_dir = Path(tc.out)
        train_dir.mkdir(parents=True, exist_ok=True)
        run = TrainingRun(tc, ctx, train_dir)
        if self.rebuild:
            self._reappend(run)
        if self.state.finished:
            last = self.state.iterations[-1].checkpoint
            if last is None:
                raise ValueError(
                    f"{self.state_path}: iteration {self.state.finished} names no checkpoint "
                    "to resume from; choose another out="
                )
            run.load(Path(last))
        else:
            run.start_from(start, optimizer=self.cfg.continue_optimizer, ema=self.cfg.continue_ema)
        return run

    # -- bookkeeping ------------------------------------------------------------------------
    def _load_state(self) -> DaggerState:
        if self.state_path.is_file():
            state = DaggerState.load(self.state_path)
            # The starting point is fixed when a run begins: the same checkpoint= argument
            # continues it even if that imitation run has written newer checkpoints since.
            same = state.checkpoint_arg == self.cfg.checkpoint
            if not same and state.checkpoint != str(resolve(self.cfg.checkpoint)):
                raise ValueError(
                    f"{self.out} continues a DAgger run from {state.checkpoint}, not "
                    f"checkpoint={self.cfg.checkpoint}; choose another out="
                )
            return state
        return DaggerState(str(resolve(self.cfg.checkpoint)), self.cfg.checkpoint)

    def _save_state(self) -> None:
        self.state.save(self.state_path)
        rows = [{"iteration": it.iteration, **it.eval} for it in self.state.iterations]
        summary: dict[str, Any] = {
            "config": asdict(self.cfg),
            "labels": self.cfg.labels,
            "iterations": rows,
        }
        if self.state.best is not None:
            summary["best"] = {**asdict(self.state.best), "link": str(self.out / BEST_LINK)}
        summary["stopped_early"] = self.state.finished < self.cfg.iterations and (
            patience_exhausted(self.state.records(), self.cfg.patience)
        )
        write_json(self.out / "summary.json", summary)

    def _keep_best(self) -> int:
        """Point ``OUT/best`` at the best recorded iteration's checkpoint (kept apart from the
        rotating training checkpoints), record it in the state; returns its iteration."""
        its = self.state.iterations
        best = its[best_index(self.state.records())]
        # Iteration 0 is the imitation checkpoint (records of older runs do not name it).
        source = Path(best.checkpoint or self.state.checkpoint)
        kept = keep_best(self.out, best.iteration, source)
        success, ret = score(best.eval)
        self.state.best = BestRecord(
            iteration=best.iteration,
            checkpoint=str(kept),
            source=str(source),
            mean=success,
            mean_return=ret if ret > float("-inf") else None,
        )
        return best.iteration

    def _record(self, record: IterationRecord | None = None) -> None:
        """Add a finished iteration (none: just reconcile after a restart) and keep the best:
        its copy and link first, then the state, then remove former bests' copies, so a kill at
        any point leaves the recorded best's copy in place for the next start to link again."""
        if record is not None:
            self.state.iterations.append(record)
        best = self._keep_best()
        self._save_state()
        prune_kept(self.out, best)

    def _sync_append_folder(self, tc: Any) -> None:
        """Roll the append folder back to the finished iterations: a killed iteration may have
        appended some of its rollouts (``appended.json`` is marked dirty while appending)."""
        append = Path(tc.data.append_dir)
        marker = self.out / "appended.json"
        seen = json.loads(marker.read_text()) if marker.is_file() else {"episodes": 0}
        clean = not seen.get("dirty") and seen["episodes"] == self.state.appended_episodes
        if self.state.finished == 0:
            # Nothing finished: start the train folder and the appended rows afresh.
            shutil.rmtree(Path(tc.out) / CHECKPOINTS, ignore_errors=True)
            clean = clean and seen["episodes"] == 0
        if not clean:
            shutil.rmtree(append, ignore_errors=True)
            self.rebuild = True

    def _stop_early(self, k: int) -> None:
        best = self.state.best.iteration if self.state.best is not None else 0
        print(
            f"[dagger] early stop before iteration {k}: no better held-out score than iteration "
            f"{best}'s for {self.cfg.patience} iteration(s) (patience={self.cfg.patience})",
            flush=True,
        )
        self._save_state()

    # -- collect ----------------------------------------------------------------------------
    def _make_collector(self, run: TrainingRun) -> Any:
        # The workers act with a copy: training keeps changing the learner's own weights.
        source = run.ema.module if run.ema is not None else run.policy
        self.acting_policy = copy.deepcopy(source).eval()
        self.actor = MixturePolicy(
            make_chunk_executor(self.acting_policy), beta=1.0, seed=self.cfg.seed
        )
        # A policy that reads no camera (the state-only baseline) collects in state mode: its
        # buffer stores no images, so rendering them would only cost time.
        obs_mode = "rgb" if self.acting_policy.cameras else "state"
        collector = make_collector(
            self.skills,
            self.actor,
            episodes=self.cfg.episodes_per_skill * len(self.skills),
            obs_mode=obs_mode,
            workers_per_skill=self.cfg.workers_per_skill,
            seed=self.cfg.seed * 7919 + 1000 * self.state.finished,
            kind=self.cfg.collector,
            frames_per_batch=self.cfg.frames_per_batch,
            max_steps=self.cfg.max_steps,
            ray_address=self.cfg.ray_address,
            coach=self.cfg.coach,
            workers=self.cfg.workers,
            robot_mesh_keep=self.cfg.robot_mesh_keep,
            # chunk labels as long as the chunks the policy trains on
            label_horizon=run.buffer.horizon if self.cfg.labels == "demonstrator_chunk" else 1,
        )
        # One iterator for the whole run: a collector's trajectory iterator does not restart.
        self.batches = iter(collector)
        return collector

    def _push_weights(self, run: TrainingRun, collector: Any, beta: float) -> None:
        """Learner weights and beta into the acting copy, then to the workers (TorchRL's weight
        update, no files)."""
        assert self.actor is not None, "the collector is made before weights are pushed"
        source = run.ema.module if run.ema is not None else run.policy
        self.acting_policy.load_state_dict(source.state_dict(), strict=True)
        self.actor.set_beta(beta)
        collector.update_policy_weights_(TensorDict.from_module(self.actor))

    def _collect(
        self, k: int, run: TrainingRun, collector: Any, beta: float
    ) -> tuple[list[Any], float]:
        """Roll out the mixture with demonstrator probability ``beta`` until every skill has
        ``episodes_per_skill`` finished episodes; returns the trajectories and the seconds."""
        assert self.batches is not None, "the collector is made before collecting"
        self._push_weights(run, collector, beta)
        t0 = time.perf_counter()
        trajectories: list[Any] = []
        counts = dict.fromkeys(self.skills, 0)
        # Per skill, not in total: a worker cycling through 4 skills gives each fewer episodes
        # than one cycling through 3 in the same time.
        while min(counts.values()) < self.cfg.episodes_per_skill:
            try:
                batch = next(self.batches)
            except RuntimeError as err:
                raise RuntimeError(
                    f"DAgger iteration {k}: a rollout worker failed (its traceback is printed "
                    f"above); nothing of this iteration was kept, rerun to resume: {err}"
                ) from err
            for t in split_trajectories(batch):
                trajectories.append(t)
                counts[skill_of(t.instruction, self.skills)] += 1
        return trajectories, time.perf_counter() - t0

    # -- append -----------------------------------------------------------------------------
    def _stage_and_append(
        self, k: int, run: TrainingRun, trajectories: list[Any], beta: float, seconds: float
    ) -> list[Any]:
        """Stage the rollouts to ``OUT/iter_k/rollouts`` (atomically), then append them to the
        replay buffer; returns the appended episodes."""
        it_dir = self.out / f"iter_{k}"
        it_dir.mkdir(parents=True, exist_ok=True)
        episodes = stage_rollouts(
            it_dir / "rollouts", trajectories, self.skills, run.buffer.meta.cameras, self.cfg.labels
        )
        self._append(run, it_dir / "rollouts")
        frames = sum(t.length for t in trajectories)
        print(
            f"[dagger] iteration {k}: beta={beta:.3f}, {len(trajectories)} rollouts "
            f"({frames} frames, {frames / max(seconds, 1e-9):.1f} frames/s), "
            f"{sum(t.success for t in trajectories)} successful, {len(episodes)} appended",
            flush=True,
        )
        return episodes

    def _append(self, run: TrainingRun, staged: Path) -> None:
        data, episodes = load_rollouts(staged)
        marker = self.out / "appended.json"
        write_json(marker, {"episodes": self.state.appended_episodes, "dirty": True})
        for e in episodes:
            run.buffer.append_episode(
                data[e.start : e.start + e.length],
                skill=e.skill,
                instruction=e.instruction,
                source=f"dagger:{staged.parent.name}",
                seed=e.seed,
            )
        self.state.appended_episodes += len(episodes)
        write_json(marker, {"episodes": self.state.appended_episodes, "dirty": False})

    def _reappend(self, run: TrainingRun) -> None:
        """Re-append the staged rollouts of the finished iterations (after a rollback)."""
        self.state.appended_episodes = 0
        for k in range(1, self.state.finished + 1):
            self._append(run, self.out / f"iter_{k}" / "rollouts")

    # -- evaluate ---------------------------------------------------------------------------
    def _evaluate(self, ckpt: Path, k: int) -> dict[str, Any]:
        """The paper's protocol on ``ckpt``, the same held-out seeds every iteration."""
        cfg = self.cfg
        report, _ = evaluate_suite(
            PolicySpec("checkpoint", str(ckpt)),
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
        )
        print(f"[dagger] iteration {k} evaluation: suite mean {report.mean:.1f}%", flush=True)
        return report.to_dict()


def _collected(
    trajectories: list[Any], appended: list[Any], seconds: float, skills: list[str]
) -> dict[str, Any]:
    """The collection summary of one iteration (``IterationRecord.collected``)."""
    frames = sum(t.length for t in trajectories)
    per_skill: dict[str, dict[str, int]] = {}
    for t in trajectories:
        s = per_skill.setdefault(skill_of(t.instruction, skills), {"rollouts": 0, "successes": 0})
        s["rollouts"] += 1
        s["successes"] += int(t.success)
    return {
        "rollouts": len(trajectories),
        "successful": int(sum(t.success for t in trajectories)),
        "frames": frames,
        "seconds": seconds,
        "frames_per_s": frames / max(seconds, 1e-9),
        "appended_episodes": len(appended),
        "appended_frames": sum(e.length for e in appended),
        "per_skill": per_skill,
    }


def run_dagger(cfg: DaggerConfig | Any) -> dict[str, Any]:
    """Run (or resume) DAgger as configured; returns ``OUT/summary.json``'s content."""
    if not isinstance(cfg, DaggerConfig):
        cfg = OmegaConf.to_object(cfg)
    return DaggerRun(cfg).run()
