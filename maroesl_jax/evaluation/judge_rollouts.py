"""The judge's rollouts, for every phase: roll out each candidate's policy in MJX, measure it, rank.

    ev = evaluate_policies(policies, env, key, gait_spec, judge=OfflineJudge(), candidate_ids=ids,
                           out_dir="runs/p2/eval")
    ev.ranking.best_id, ev.order, ev.candidates[i].wall_s

For every candidate: a deterministic rollout of `n_envs` envs for `episode_s` seconds with the
env's auto-reset (a fall starts a new episode and counts), gait metrics of every env
(`maroesl_jax.rewards.gait_metrics`) and their match to the demo's GaitSpec, falls, forward speed,
and a frame grid of env 0 over one stride for the judge. The K candidates roll out in one program
(ppo.rollout.rollout_many, padded to `pad_to` so that the phases' populations share it): on an
H200 one candidate's 16 x 10 s took about 3 s, bound by the episode's length, not by the GPU.
All candidates start from the same reset keys (common random numbers), so the
comparison is not decided by which one got the easier starts. The env should draw its starts
(`env.params.nominal_dynamics`, what `learn` uses): with every randomization off, the n envs of a
deterministic policy run one episode n times. The judge the caller passes in
(design's offline or VLM judge) ranks the `RolloutSummary`s.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from typing import Any, Sequence

import jax
import numpy as np

from maroesl_jax.compile_clock import compile_clock
from maroesl_jax.evaluation.rollouts import control_dt, measure_trajectory, rollout_summary, task_for
from maroesl_jax.gait import GaitSpec
from maroesl_jax.ppo.envspec import EnvSpec, env_spec as _env_spec
from maroesl_jax.ppo.networks import Policy
from maroesl_jax.ppo.rollout import Trajectory, qpos_from_trajectory, rollout_many
from maroesl_jax.roles import DemoReference, Judge, Ranking, RolloutSummary
from maroesl_jax.treeutil import raw_key


@dataclasses.dataclass(frozen=True)
class EvalConfig:
    """How each candidate is rolled out and shown to the judge."""

    n_envs: int = 16
    """Parallel evaluation envs per candidate (episodes run with auto-reset)."""
    episode_s: float = 10.0
    """Rollout length in seconds."""
    warmup_s: float = 1.0
    """Left out of speed and gait statistics (the start from standing), not out of the fall count."""
    deterministic: bool = True
    """Act with the mean action (IQL's evaluation convention)."""
    render: bool = True
    """Render a frame grid of env 0 for the judge (needs an OpenGL backend, see env/render.py)."""
    grid_frames: int = 8
    """Frames in the grid, spread evenly over one stride in the middle of the rollout."""
    grid_cols: int = 4
    """Columns of the grid."""
    frame_width: int = 240
    frame_height: int = 180
    camera: str = "side"
    """Camera of the Go2 scene (side, track or side_fixed)."""

    def __post_init__(self):
        if self.n_envs < 1 or not self.episode_s > 0 or self.warmup_s < 0 or self.warmup_s >= self.episode_s:
            raise ValueError(
                f"EvalConfig needs n_envs >= 1 and 0 <= warmup_s < episode_s, got n_envs={self.n_envs}, "
                f"warmup_s={self.warmup_s}, episode_s={self.episode_s}"
            )
        if self.grid_frames < 1 or self.grid_cols < 1:
            raise ValueError("EvalConfig.grid_frames and grid_cols must be >= 1")


@dataclasses.dataclass
class CandidateEval:
    """One candidate's evaluation. Times in seconds; speeds in m/s."""

    candidate_id: str
    index: int
    falls: int
    episodes: int
    fall_rate: float
    forward_speed: float
    commanded_speed: float
    speed_error: float
    gait_match: float  # mean gait_match score over envs (0 when not periodic)
    gait_class_fraction: float  # fraction of envs whose measured gait class equals the spec's
    gait: dict  # env 0's GaitMetrics (as a dict), or {} when the rollout was too short
    score: float = math.nan  # the judge's total, 0-100
    rank: int = -1  # 0 = best
    grid_path: str | None = None
    rollout_s: float = 0.0  # its share (1/K) of the K candidates' one rollout, compile included
    metrics_s: float = 0.0
    render_s: float = 0.0
    wall_s: float = 0.0  # rollout + metrics + render of this candidate
    includes_compile: bool = False  # the rollout compiled (or loaded) its program
    notes: list = dataclasses.field(default_factory=list)
    summary: RolloutSummary | None = dataclasses.field(default=None, repr=False)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("summary")
        return d


@dataclasses.dataclass
class OfflineEvaluation:
    """All candidates' evaluations, the judge's ranking, and the order best-first."""

    candidates: list[CandidateEval]
    ranking: Ranking
    order: list[str]
    wall_s: float

    def scores(self) -> dict[str, float]:
        return {c.candidate_id: c.score for c in self.candidates}

    def to_dict(self) -> dict:
        return dict(
            candidates=[c.to_dict() for c in self.candidates],
            ranking=self.ranking.to_dict(),
            order=list(self.order),
            wall_s=self.wall_s,
        )


# --- frames ------------------------------------------------------------------------------------------


def tile_frames(frames: np.ndarray, cols: int) -> np.ndarray:
    """[n, H, W, 3] frames -> one [rows * H, cols * W, 3] image (row-major, black padding)."""
    n, h, w, c = frames.shape
    cols = min(cols, n)
    rows = int(math.ceil(n / cols))
    grid = np.zeros((rows * h, cols * w, c), dtype=frames.dtype)
    for i, f in enumerate(frames):
        r, q = divmod(i, cols)
        grid[r * h : (r + 1) * h, q * w : (q + 1) * w] = f
    return grid


def grid_frame_indices(n_steps: int, dt: float, stride_hz: float, n_frames: int) -> np.ndarray:
    """n_frames control steps spread over one stride, centred in the rollout."""
    span = max(1, int(round(1.0 / (stride_hz * dt))))
    start = max(0, min(n_steps - span, n_steps // 2 - span // 2))
    return np.unique(np.linspace(start, min(n_steps - 1, start + span - 1), n_frames).round().astype(int))


def _render_model(cfg: EvalConfig) -> Any:
    """The full Go2 model for the grids; None without rendering; the exception when it failed to load."""
    if not cfg.render:
        return None
    try:
        from maroesl_jax.env.go2_model import load_mj_model

        return load_mj_model("full")
    except Exception as e:  # noqa: BLE001 - rendering is optional
        return e


def _render_grid(traj: Trajectory, cfg: EvalConfig, spec: GaitSpec, dt: float, mj_model) -> np.ndarray:
    from maroesl_jax.env.render import render_qpos

    qpos = qpos_from_trajectory(traj)[:, 0]
    idx = grid_frame_indices(qpos.shape[0], dt, spec.stride_hz, cfg.grid_frames)
    frames = render_qpos(
        qpos[idx], width=cfg.frame_width, height=cfg.frame_height, camera=cfg.camera, mj_model=mj_model
    )
    return tile_frames(frames, cfg.grid_cols)


def _judge_frames(
    traj: Trajectory, cfg: EvalConfig, spec: GaitSpec, dt: float, mj_model, out_dir: str | None, cid: str
) -> tuple[list[str], np.ndarray | None, str | None]:
    """(notes, grid, grid_path): the frame grid for the judge, written to out_dir when there is one, or
    a note saying why there are no frames."""
    notes, grid, grid_path = [], None, None
    if not cfg.render:
        return notes, grid, grid_path
    if isinstance(mj_model, Exception):
        notes.append(f"no frames: the render model failed to load ({mj_model})")
        return notes, grid, grid_path
    try:
        grid = _render_grid(traj, cfg, spec, dt, mj_model)
    except Exception as e:  # noqa: BLE001 - e.g. RenderError without GL; the judge copes
        notes.append(f"no frames: {e}")
    if grid is not None and out_dir:
        import cv2

        grid_path = os.path.join(out_dir, f"{cid}_grid.png")
        cv2.imwrite(grid_path, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
    return notes, grid, grid_path


# --- the loop ----------------------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class _Setting:
    """What every candidate's evaluation shares."""

    env: Any
    key: jax.Array
    spec: GaitSpec
    cfg: EvalConfig
    spec_env: EnvSpec
    mj_model: Any
    out_dir: str | None


def _evaluate_one(
    s: _Setting, i: int, cid: str, traj: Trajectory, dt: float, rollout_s: float, first: bool
) -> CandidateEval:
    """Candidate i's measurements and frames from its rollout `traj` (on the host)."""
    cfg = s.cfg
    t1 = time.perf_counter()
    measured = measure_trajectory(traj, s.spec, cfg.warmup_s)
    t2 = time.perf_counter()
    notes, grid, grid_path = _judge_frames(traj, cfg, s.spec, dt, s.mj_model, s.out_dir, cid)
    t3 = time.perf_counter()
    summary = rollout_summary(traj, cid, measured, grid=grid_path or grid)
    return CandidateEval(
        candidate_id=cid,
        index=i,
        falls=measured["falls"],
        episodes=measured["episodes"],
        fall_rate=measured["fall_rate"],
        forward_speed=measured["forward_speed"],
        commanded_speed=measured["commanded_speed"],
        speed_error=measured["speed_error"],
        gait_match=measured["gait_match"],
        gait_class_fraction=measured["gait_class_fraction"],
        gait=measured["gait"],
        grid_path=grid_path,
        rollout_s=rollout_s,
        metrics_s=t2 - t1,
        render_s=t3 - t2,
        wall_s=rollout_s + t3 - t1,
        includes_compile=first,
        notes=notes,
        summary=summary,
    )


def _rollouts(policies, tasks, env, cfg: EvalConfig, steps: int, key, spec_env, pad_to) -> list[Trajectory]:
    """Each policy's trajectory: one rollout_many per network layout among them (one, unless a
    phase-3 duel sets policies of two layouts side by side), in the policies' order."""
    layout = [(p.net, p.action_size) for p in policies]
    trajs: list = [None] * len(policies)
    for net in dict.fromkeys(layout):
        idx = [i for i, n in enumerate(layout) if n == net]
        run = rollout_many(
            [policies[i] for i in idx],
            env,
            cfg.n_envs,
            steps,
            key,
            [tasks[i] for i in idx],
            cfg.deterministic,
            spec_env,
            pad_to=pad_to,
        )
        for i, traj in zip(idx, run):
            trajs[i] = traj
    return trajs


def _candidate_ids(policies: Sequence[Policy], candidate_ids: Sequence[str] | None, spec: Any) -> list[str]:
    if not policies:
        raise ValueError("evaluate_policies needs at least one policy")
    if not isinstance(spec, GaitSpec):
        raise TypeError(f"spec must be the demo's GaitSpec, got {type(spec).__name__}")
    ids = (
        [f"c{k}" for k in range(len(policies))] if candidate_ids is None else [str(c) for c in candidate_ids]
    )
    if len(ids) != len(policies) or len(set(ids)) != len(ids):
        raise ValueError(f"need one unique candidate id per policy: {len(policies)} policies, ids {ids}")
    return ids


def evaluate_policies(
    policies: Sequence[Policy],
    env: Any,
    key: jax.Array,
    gait_spec: GaitSpec,
    *,
    judge: Judge,
    candidate_ids: Sequence[str] | None = None,
    cfg: EvalConfig = EvalConfig(),
    env_spec: EnvSpec | Any = None,
    task: Any = None,
    tasks: Sequence[Any] | None = None,
    out_dir: str | None = None,
    demo: DemoReference | None = None,
    pad_to: int | None = None,
) -> OfflineEvaluation:
    """Roll out, measure, render and rank K policies (see the module docstring).

    gait_spec: the demo's GaitSpec (metrics target and, without `task`, the env task: its command
    and gait clock). tasks: one task per policy instead (each candidate's own clock and command).
    judge: any roles.Judge (design.OfflineJudge() ranks by numbers). out_dir: where frame grids
    are written (<out_dir>/<id>_grid.png); without it grids stay in memory. pad_to: roll out this
    many policies (rollout_many), so that populations of every size up to it share one program.
    """
    ids = _candidate_ids(policies, candidate_ids, gait_spec)
    spec_env = _env_spec(env_spec)
    task = task_for(spec_env, env, gait_spec) if task is None else task
    tasks = [task] * len(ids) if tasks is None else list(tasks)
    if len(tasks) != len(ids):
        raise ValueError(
            f"evaluate_policies needs one task per policy: {len(ids)} policies, {len(tasks)} tasks"
        )
    s = _Setting(
        env=env,
        key=raw_key(key),
        spec=gait_spec,
        cfg=cfg,
        spec_env=spec_env,
        mj_model=_render_model(cfg),
        out_dir=out_dir,
    )
    if out_dir:
        os.makedirs(out_dir, exist_ok=True)

    t_all = time.perf_counter()
    dt = control_dt(env, spec_env, s.key, task)
    steps = int(math.ceil(cfg.episode_s / dt))
    with compile_clock() as clock:
        trajs = _rollouts(policies, tasks, env, cfg, steps, s.key, spec_env, pad_to)
    share, built = (time.perf_counter() - t_all) / len(ids), clock.n_compiles > 0
    evals = [
        _evaluate_one(s, i, cid, traj, dt, share, built) for i, (cid, traj) in enumerate(zip(ids, trajs))
    ]

    demo = demo if demo is not None else DemoReference(spec=gait_spec)
    ranking = judge.rank(demo, [e.summary for e in evals])
    order = ranking.order()
    for r, i in enumerate(order):
        evals[i].rank = r
        evals[i].score = float(ranking.scores[i])
    return OfflineEvaluation(
        candidates=evals, ranking=ranking, order=[ids[i] for i in order], wall_s=time.perf_counter() - t_all
    )
