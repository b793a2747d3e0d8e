"""The run context that every stage of `learn` reads, what a stage returns, and where a run
directory keeps candidates.

A stage returns a StageRecord, a frozen dataclass whose to_dict is the stage's marker
stages/<name>.json; a rerun reads the marker back with from_dict instead of running the stage.

A phase's round r lives under `<phase>/round<r>/`: the designer's candidates.json and sources,
the trained policies in `policies/<candidate id>/`, the evaluations and the judge's ranking.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import hashlib
import sys
import threading
import types
from pathlib import Path
from typing import TYPE_CHECKING, Any, Callable, ClassVar, TypeVar

import jax

from maroesl_jax.pipeline.config import LearnConfig
from maroesl_jax.pipeline.rundir import RunDir

if TYPE_CHECKING:  # for the annotations only: importing them would load the env and the design roles
    from maroesl_jax.env.go2 import Go2Env
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.ppo.dataset import Dataset
    from maroesl_jax.roles import CandidateReward, DemoReference, DesignContext, Designer, Judge


R = TypeVar("R", bound="StageRecord")


class PipelineError(RuntimeError):
    """A problem of the input or of the run that the user has to act on (exit code 1)."""


def say(msg: str) -> None:
    """A progress line of the pipeline (stderr: stdout is left to the summary)."""
    print(msg, file=sys.stderr, flush=True)


# ----------------------------------------------------------------------------------- stage records

CLOCK_KEYS = ("compile", "wall_s", "wall_s_earlier_attempts", "finished_at")


@dataclasses.dataclass(frozen=True)
class StageClock:
    """What RunDir.run_stage adds to a stage's record: the wall time (with the kept work of killed
    attempts), the finishing attempt's compile timings (compile_clock) and when it finished."""

    wall_s: float
    compile: dict | None = None
    wall_s_earlier_attempts: float | None = None
    finished_at: str | None = None

    def to_dict(self) -> dict:
        d = dict(
            compile=self.compile,
            wall_s=self.wall_s,
            wall_s_earlier_attempts=self.wall_s_earlier_attempts,
            finished_at=self.finished_at,
        )
        return {k: v for k, v in d.items() if v is not None or k == "wall_s"}

    @classmethod
    def from_dict(cls, d: dict) -> StageClock | None:
        """The clock in a stage's record; None for a result that is not a stage's record."""
        return cls(**{k: d[k] for k in CLOCK_KEYS if k in d}) if "wall_s" in d else None


def optional() -> Any:
    """A field that records of older versions lack: to_dict leaves it out while it is None."""
    return dataclasses.field(default=None, metadata={"optional": True})


def plain(x: Any) -> Any:
    """`x` as json.loads gives it back: records and GaitSpecs as dicts, tuples as lists."""
    if hasattr(x, "to_dict"):
        return plain(x.to_dict())
    if isinstance(x, (list, tuple)):
        return [plain(v) for v in x]
    if isinstance(x, dict):
        return {k: plain(v) for k, v in x.items()}
    return x


def fields_of(record: Any) -> dict:
    """A dataclass's fields by name, unconverted: a record of a subclass built from one of its base."""
    return {f.name: getattr(record, f.name) for f in dataclasses.fields(record)}


@dataclasses.dataclass(frozen=True)
class StageRecord:
    """What a stage returns. to_dict is its record, flat: the fields in order, then the clock;
    from_dict(to_dict(x)) == x. Sequences are tuples; DECODE names how a subclass reads a nested
    field back (a GaitSpec, records in a tuple).

    clock: what RunDir.run_stage added (None for a result not run as a stage).
    extra: the keys of a record that are no field (one written by another version), kept as read,
    so that the summary of a resumed run carries them as before. A field that such a record
    lacks reads as its default, else None."""

    DECODE: ClassVar[dict[str, Callable[[Any], Any]]] = {}
    clock: StageClock | None = dataclasses.field(default=None, kw_only=True)
    extra: dict = dataclasses.field(default_factory=dict, kw_only=True)

    @classmethod
    def record_fields(cls) -> list[dataclasses.Field]:
        return [f for f in dataclasses.fields(cls) if f.name not in ("clock", "extra")]

    def to_dict(self) -> dict:
        d = {
            f.name: plain(getattr(self, f.name))
            for f in self.record_fields()
            if not (f.metadata.get("optional") and getattr(self, f.name) is None)
        }
        return dict(d, **self.extra, **(self.clock.to_dict() if self.clock else {}))

    @classmethod
    def from_dict(cls: type[R], d: dict) -> R:
        fields = cls.record_fields()
        kw = {}
        for f in fields:
            if f.name in d:
                v = d[f.name]
                kw[f.name] = cls.DECODE[f.name](v) if v is not None and f.name in cls.DECODE else v
            elif f.default is dataclasses.MISSING:
                kw[f.name] = None
        known = {f.name for f in fields} | set(CLOCK_KEYS)
        return cls(**kw, clock=StageClock.from_dict(d), extra={k: v for k, v in d.items() if k not in known})


# ----------------------------------------------------------------------------------- the run context


@dataclasses.dataclass
class Run:
    """What every stage needs; built once per process (the fields after `key` by run_record.start_run)."""

    rd: RunDir
    cfg: LearnConfig
    video: Path
    mode: str  # "maroesl" or "sds"
    gait_hint: str | None
    task_hint: str
    key: jax.Array
    env: Go2Env | None = None  # training env
    eval_env: Go2Env | None = None  # judge and final rollouts: nominal physics, drawn starts
    designer: Designer | None = None
    judge: Judge | None = None
    analysis: types.SimpleNamespace | None = None  # analyze.analysis_view: the gait fields of analysis.json
    demo: DemoReference | None = None
    ctx: DesignContext | None = None  # the designer's context; each round's feedback extends it
    best: tuple[str, float] | None = None
    """(candidate id, judge score) of the best candidate judged so far, for the live view."""
    datasets: dict[str, Dataset] = dataclasses.field(default_factory=dict)
    """Phase-1 datasets this process trained (PPO dir -> Dataset): phase 2 takes them from memory
    instead of reading gigabytes back from disk; a resumed run reads the files."""
    precompiling: Any = None
    """Programs being built in the background (pipeline.precompile.Builds), or None."""
    clip_legs: cf.Future | None = None
    """The clip's side of the final video DTW (final.clip_leg_features), read on the host from
    the start of the run; None: the final stage reads it itself."""

    def stage(self, name: str, record: type[R], fn: Callable[[], R]) -> R:
        """Stage `name`: fn() as a `record`, or, when a rerun finds the stage finished, its record read back."""
        so_far = f" | best so far {self.best[0]} ({self.best[1]:.1f})" if self.best else ""
        say(f"[{self.mode}] {name}{so_far}")
        result = record.from_dict(self.rd.run_stage(name, lambda: fn().to_dict(), log=say))
        score = getattr(result, "best_score", None)
        if isinstance(score, (int, float)) and (self.best is None or score > self.best[1]):
            self.best = (result.best_id, float(score))
        return result

    def subkey(self, name: str) -> jax.Array:
        """A key per stage name: stages stay reproducible whichever of them a resumed run redoes."""
        salt = int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little") & 0x7FFFFFFF
        return jax.random.fold_in(self.key, salt)


def in_background(fn: Callable, *args, name: str | None = None) -> cf.Future:
    """fn(*args) in a daemon thread, so that an error or Ctrl-C in the main thread does not wait
    for it: a future of its result, or of what it raised. The thread is named `name` (else after
    fn); builds' names start with compile_cache.BUILD_THREAD."""
    future: cf.Future = cf.Future()

    def work():
        if future.set_running_or_notify_cancel():
            try:
                future.set_result(fn(*args))
            except BaseException as e:  # noqa: BLE001 - handed to whoever collects the result
                future.set_exception(e)

    threading.Thread(target=work, name=name or getattr(fn, "__name__", "background"), daemon=True).start()
    return future


def final_warmup_s(episode_s: float) -> float:
    """Seconds the final statistics leave out at each episode's start: 1 s, but at most half an episode
    (a warm-up as long as the tiny preset's 1 s episodes left the gait metrics one sample)."""
    return min(1.0, episode_s / 2)


def candidate_dir(phase: str, r: int) -> str:
    """Round r of a phase, relative to the run directory."""
    return f"{phase}/round{r}"


def policy_dir(run: Run, phase: str, r: int, cid: str) -> Path:
    """Where round r of a phase saved candidate cid's trained policy."""
    return run.rd.path(candidate_dir(phase, r), "policies", cid)


def load_candidates(run: Run, phase: str, r: int, only_ok: bool = True) -> list[CandidateReward]:
    """The candidates a round's design stage saved (by default those whose reward compiled)."""
    from maroesl_jax.roles import load_candidates as read_candidates

    cands = read_candidates(run.rd.path(f"{candidate_dir(phase, r)}/candidates.json"))
    return [c for c in cands if c.ok] if only_ok else cands


def candidate(run: Run, phase: str, r: int, cid: str) -> CandidateReward:
    """Candidate `cid` of a phase's round r, as saved by its design stage."""
    return {c.id: c for c in load_candidates(run, phase, r)}[cid]


def with_set_speed(run: Run, gait_spec: GaitSpec) -> GaitSpec:
    """`gait_spec` at design.forward_speed when that is set (it overrides the video's speed)."""
    speed = run.cfg.design.forward_speed
    return gait_spec if speed is None else dataclasses.replace(gait_spec, forward_speed=float(speed))


def candidate_gait_spec(run: Run, cand: CandidateReward) -> GaitSpec:
    """The gait a candidate is trained and rolled out under: its own spec, else the demo's."""
    # A set speed holds for a VLM candidate's own spec too.
    return run.demo.spec if cand.spec is None else with_set_speed(run, cand.spec)


def policy_meta(run: Run, cand: CandidateReward, phase: str) -> dict:
    """What a trained policy records of its candidate: the gait and env it was trained under, its reward."""
    from maroesl_jax.env import go2

    spec = candidate_gait_spec(run, cand)
    return dict(
        candidate_id=cand.id,
        phase=phase,
        gait_spec=spec.to_dict(),
        env_params=dataclasses.asdict(go2.params_for_gait(run.env.params, spec)),
        reward_source=cand.source,
    )


def load_trained_policy(path: Path):
    """The policy saved in `path` (a PPO policy directory), without its metadata."""
    from maroesl_jax.ppo import load_policy

    return load_policy(str(path))[0]
