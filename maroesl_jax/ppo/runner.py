"""The Python loop around `train_chunk`: checkpoints, resume, logs, NaN reports, dataset files.

    result = run(trainer, key, run_dir="runs/trot", tasks=..., warm_start=...)

With a run_dir: <run_dir>/config.json, checkpoints/<iteration>/ (orbax), metrics/candidate_<k>.jsonl,
dataset/part_<iteration>.npz (transitions collected since the previous checkpoint). Rerunning
the same call resumes from the newest checkpoint: metric lines and dataset parts written after
it are dropped, and training continues bit-identically (same keys, env states, optimizer).
"""

from __future__ import annotations

import contextlib
import dataclasses
import glob
import json
import os
import sys
import time
from typing import Any, Callable

import jax
import numpy as np

from maroesl_jax import progress as progress_lines
from maroesl_jax.ppo.checkpoint import Checkpointer
from maroesl_jax.ppo.config import PPOConfig
from maroesl_jax.ppo.dataset import (
    Dataset,
    jsonable,
    concat_datasets,
    flatten_rows,
    load_dataset,
    save_dataset,
    to_numpy,
)
from maroesl_jax.ppo.logging import MetricsLog, Progress
from maroesl_jax.ppo.train import Trainer, TrainState


@dataclasses.dataclass
class Stopped:
    candidate: int
    iteration: int
    reason: str  # "nan_reward" or "nan_loss"


@dataclasses.dataclass
class RunResult:
    state: TrainState
    metrics: dict[str, np.ndarray]  # name -> [iterations run in this call, K]
    dataset: Dataset | None  # everything collected by the run (resumed parts included)
    stopped: list[Stopped]
    iterations: int  # iterations completed in total
    env_steps: int  # env steps of all candidates in total
    train_s: float  # wall time of this call's chunks (compile included)
    first_chunk_s: float | None  # wall time of the first chunk (holds the compile)
    ended_early: bool = False  # on_chunk stopped the run before its iteration budget


def _config_dict(trainer: Trainer) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(trainer.cfg), default=repr))


def load_run_dataset(run_dir: str) -> Dataset | None:
    parts = sorted(glob.glob(os.path.join(run_dir, "dataset", "part_*.npz")))
    if not parts:
        return None
    return concat_datasets([load_dataset(p)[0] for p in parts])


class _DatasetBuffer:
    def __init__(self, trainer: Trainer, run_dir: str | None, metadata: dict):
        self.cfg = trainer.cfg.dataset
        self.k = trainer.num_candidates
        self.run_dir = run_dir
        self.metadata = metadata
        self.pending: list[Dataset] = []
        self.saved: list[Dataset] = []
        self.counts = np.zeros(self.k, np.int64)

    def resume(self, iteration: int) -> None:
        if not self.run_dir:
            return
        for p in glob.glob(os.path.join(self.run_dir, "dataset", "part_*.npz")):
            if int(os.path.basename(p)[5:-4]) > iteration:
                os.remove(p)
        ds = load_run_dataset(self.run_dir)
        if ds is not None:
            self.saved.append(ds)
            for k in range(self.k):
                self.counts[k] = int(np.sum(np.asarray(ds.candidate_id) == k))

    def add(self, data: Dataset) -> None:
        data = to_numpy(data)  # [G, K, T, M, ...]
        budget = self.cfg.max_transitions
        for k in range(self.k):
            rows = flatten_rows(jax.tree.map(lambda x: x[:, k], data))
            if budget is not None:
                rows = rows.take(slice(0, max(0, budget - int(self.counts[k]))))
            if len(rows):
                self.pending.append(rows)
                self.counts[k] += len(rows)

    def flush(self, iteration: int) -> None:
        if not self.pending:
            return
        part = concat_datasets(self.pending)
        self.pending = []
        if self.run_dir:
            save_dataset(
                os.path.join(self.run_dir, "dataset", f"part_{iteration:08d}.npz"), part, self.metadata
            )
        self.saved.append(part)

    def result(self) -> Dataset | None:
        parts = self.saved + self.pending
        return concat_datasets(parts) if parts else None


@dataclasses.dataclass
class _Outputs:
    """Where a run's results go: checkpoints and metric lines (with a run_dir), the dataset buffer
    (when collecting), and the metadata stored with checkpoints and dataset files."""

    ckpt: Checkpointer | None
    log: MetricsLog | None
    buffer: _DatasetBuffer | None
    meta: dict
    steps_per_iter: int
    on_save: Callable[[int], None] | None

    @classmethod
    def open(
        cls,
        trainer: Trainer,
        run_dir: str | None,
        metadata: dict | None,
        on_save: Callable[[int], None] | None,
    ) -> "_Outputs":
        cfg, k_count = trainer.cfg, trainer.num_candidates
        meta = dict(
            metadata or {},
            component_names=list(trainer.component_names),
            num_candidates=k_count,
            env=trainer.spec.name,
            env_params=jsonable(getattr(trainer.env, "params", None)),
        )
        ckpt = log = None
        if run_dir:
            os.makedirs(run_dir, exist_ok=True)
            with open(os.path.join(run_dir, "config.json"), "w") as f:
                json.dump(dict(ppo=_config_dict(trainer), metadata=meta), f, indent=1, default=repr)
            ckpt = Checkpointer(os.path.join(run_dir, "checkpoints"), max_to_keep=cfg.keep_checkpoints)
            log = MetricsLog(run_dir, k_count)
        buffer = _DatasetBuffer(trainer, run_dir, meta) if cfg.dataset.collect else None
        return cls(
            ckpt=ckpt,
            log=log,
            buffer=buffer,
            meta=meta,
            steps_per_iter=trainer.env_steps_per_iteration(),
            on_save=on_save,
        )

    def save(self, it: int, state: TrainState, stopped: list[Stopped], ended_early: bool = False) -> None:
        if self.buffer is not None:
            self.buffer.flush(it)
        if self.ckpt is not None:
            self.ckpt.save(
                it,
                state,
                dict(
                    iteration=it,
                    env_steps=it * self.steps_per_iter,
                    stopped=[dataclasses.asdict(s) for s in stopped],
                    metadata=self.meta,
                    ended_early=ended_early,
                ),
            )
            if self.on_save is not None:
                self.on_save(it)


def _restore_or_init(
    trainer: Trainer, out: _Outputs, key: jax.Array, tasks: Any, warm_start: Any, resume: bool, progress: bool
) -> tuple[TrainState, list[Stopped], bool]:
    """The newest checkpoint's state, its stopped candidates and whether on_chunk ended the run
    there, when resuming; else a fresh state. Starting over drops what an earlier attempt left
    in the run dir."""
    ckpt, log, buffer = out.ckpt, out.log, out.buffer
    if ckpt is not None and resume and ckpt.latest_step() is not None:
        step = ckpt.latest_step()
        try:
            state, saved_meta = ckpt.restore(trainer.abstract_state(tasks, warm_start), step)
        except Exception as e:  # orbax raises assorted errors on a structure/shape mismatch
            raise RuntimeError(
                f"checkpoint {ckpt.directory}/{step} does not fit this PPO setup ({e}); "
                "use another run_dir, or resume=False to start over"
            ) from e
        log.truncate_after(step)
        if buffer is not None:
            buffer.resume(step)
        print(f"[ppo] resumed from {ckpt.directory}/{step}", file=sys.stderr, flush=True)
        return (
            state,
            [Stopped(**s) for s in saved_meta.get("stopped", [])],
            bool(saved_meta.get("ended_early")),
        )
    # Starting over: drop what an earlier attempt wrote (one killed before its first
    # checkpoint, or any with resume=False), or its lines and parts would join this run's.
    if log is not None:
        ckpt.clear()
        log.truncate_after(0)
        if buffer is not None:
            buffer.resume(0)
    cfg = trainer.cfg
    waiting = (
        progress_lines.waiting(
            f"[ppo] compiling and running the env reset ({trainer.num_candidates} "
            f"candidates x {cfg.num_envs} envs)"
        )
        if progress
        else contextlib.nullcontext()
    )
    with waiting:
        return trainer.init(key, tasks, warm_start), [], False


def _timed_chunk(trainer: Trainer, state: TrainState, announce: bool) -> tuple[TrainState, dict, Any, float]:
    """One train_chunk with its metrics on the host, and its wall time (announced: the first, with its compile)."""
    cfg = trainer.cfg
    t0 = time.perf_counter()
    first = (
        progress_lines.waiting(
            f"[ppo] compiling the PPO program (K={trainer.num_candidates}, {cfg.num_envs} "
            f"envs each) and running its first {cfg.chunk_iters} iterations"
        )
        if announce
        else contextlib.nullcontext()
    )
    with first:
        state, metrics, data = trainer.train_chunk(state)
        metrics = {n: np.asarray(v) for n, v in jax.device_get(metrics).items()}
    return state, metrics, data, time.perf_counter() - t0


def _note_stopped(metrics: dict, alive: np.ndarray, start: int, stopped: list[Stopped]) -> np.ndarray:
    """Record (in `stopped`) and report the candidates this chunk stopped on NaN; their new alive flags."""
    for k in np.flatnonzero(alive & (metrics["alive"][-1] == 0)):
        i = int(np.flatnonzero(metrics["alive"][:, k] == 0)[0])
        reason = "nan_reward" if metrics["nan_reward"][i, k] else "nan_loss"
        stopped.append(Stopped(candidate=int(k), iteration=start + i + 1, reason=reason))
        print(
            f"[ppo] candidate {k}: {'reward' if reason == 'nan_reward' else 'loss or parameters'} became "
            f"NaN/inf at iteration {start + i + 1}; the candidate is stopped and keeps its last good state "
            f"(iteration {start + i}), in memory and in every later checkpoint. The other candidates go on.",
            file=sys.stderr,
            flush=True,
        )
    return metrics["alive"][-1] > 0


def _record_chunk(
    out: _Outputs,
    cfg: PPOConfig,
    metrics: dict,
    data: Any,
    alive: np.ndarray,
    start: int,
    stopped: list[Stopped],
    train_s: float,
) -> np.ndarray:
    """The chunk's transitions into the dataset buffer, its NaN stops noted, its metrics logged;
    the new alive flags."""
    if out.buffer is not None and data is not None:
        out.buffer.add(data)
    alive = _note_stopped(metrics, alive, start, stopped)
    if out.log is not None:
        out.log.write(metrics, start, cfg.num_envs * cfg.unroll_length, train_s)
    return alive


def _save_after_chunk(
    out: _Outputs,
    cfg: PPOConfig,
    state: TrainState,
    stopped: list[Stopped],
    alive: np.ndarray,
    start: int,
    iteration: int,
    stop: bool,
) -> bool:
    """Checkpoint when due (every checkpoint_every, at the end, on a stop, when all are dead);
    True when the run ends here."""
    if not alive.any():
        print("[ppo] every candidate stopped on NaN; saving and ending the run", file=sys.stderr, flush=True)
        out.save(iteration, state, stopped)
        return True
    if (
        stop
        or iteration // cfg.checkpoint_every > start // cfg.checkpoint_every
        or iteration >= cfg.num_iterations
    ):
        out.save(iteration, state, stopped, ended_early=stop)
    return stop


def _merge_chunks(chunks: list[dict]) -> dict:
    """Per-chunk metrics [chunk_iters, K] joined into [iterations, K]."""
    return {n: np.concatenate([c[n] for c in chunks]) for n in chunks[0]} if chunks else {}


def run(
    trainer: Trainer,
    key: jax.Array,
    run_dir: str | None = None,
    tasks: Any = None,
    warm_start: Any = None,
    resume: bool = True,
    progress: bool = True,
    metadata: dict | None = None,
    on_chunk: Callable[[int, dict, TrainState], None] | None = None,
    on_save: Callable[[int], None] | None = None,
    stop_is_final: bool = False,
) -> RunResult:
    """Train for trainer.cfg.num_iterations (resuming from run_dir's newest checkpoint if any).

    metadata: JSON-able facts stored with checkpoints and dataset files (env params, gait spec,
    reward sources). on_chunk(iteration, metrics, state) is called after every chunk; when it
    returns True the run stops there (after a checkpoint), e.g. for a wall-clock budget. With
    stop_is_final, a run that on_chunk stopped stays stopped when it is resumed (a bar met is met;
    a wall-clock budget would rather go on). on_save(iteration) is called after each checkpoint
    (with run_dir) is written.
    """
    cfg = trainer.cfg
    out = _Outputs.open(trainer, run_dir, metadata, on_save)
    steps_per_iter = out.steps_per_iter
    state, stopped, ended_early = _restore_or_init(trainer, out, key, tasks, warm_start, resume, progress)
    out.meta["tasks"] = jsonable(jax.device_get(state.task))  # per candidate: command range and gait clock
    iteration = int(np.asarray(state.iteration)[0])
    progress_line = Progress(cfg.num_iterations, enabled=progress)
    chunks: list[dict] = []
    train_s, first_chunk_s = 0.0, None
    alive = np.asarray(state.alive).copy()
    stop = stop_is_final and ended_early

    while iteration < cfg.num_iterations and not stop:
        state, metrics, data, dt = _timed_chunk(trainer, state, announce=progress and not chunks)
        train_s += dt
        first_chunk_s = dt if first_chunk_s is None else first_chunk_s
        start = iteration
        iteration += cfg.chunk_iters
        chunks.append(metrics)
        alive = _record_chunk(out, cfg, metrics, data, alive, start, stopped, train_s)
        stop = bool(on_chunk(iteration, metrics, state)) if on_chunk is not None else False
        progress_line.update(
            iteration,
            iteration * steps_per_iter,
            cfg.chunk_iters * steps_per_iter / dt,
            metrics,
            note="incl. compile" if len(chunks) == 1 else "",
        )
        if _save_after_chunk(out, cfg, state, stopped, alive, start, iteration, stop):
            break

    if out.ckpt is not None:
        out.ckpt.close()
    return RunResult(
        state=state,
        metrics=_merge_chunks(chunks),
        dataset=out.buffer.result() if out.buffer else None,
        stopped=stopped,
        iterations=iteration,
        env_steps=iteration * steps_per_iter,
        train_s=train_s,
        first_chunk_s=first_chunk_s,
        ended_early=stop,
    )
