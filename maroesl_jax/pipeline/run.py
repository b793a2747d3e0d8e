"""The run context that every stage of `learn` reads, and where a run directory keeps candidates.

A phase's round r lives under `<phase>/round<r>/`: the designer's candidates.json and sources,
the trained policies in `policies/<candidate id>/`, the evaluations and the judge's ranking.
"""

from __future__ import annotations

import dataclasses
import hashlib
import sys
import types
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import jax

from maroesl_jax.pipeline.config import LearnConfig
from maroesl_jax.pipeline.rundir import RunDir

if TYPE_CHECKING:  # for the annotations only: importing them would load the env and the design roles
    from maroesl_jax.env.go2 import Go2Env
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.ppo.dataset import Dataset
    from maroesl_jax.roles import CandidateReward, DemoReference, DesignContext, Designer, Judge


class PipelineError(RuntimeError):
    """A problem of the input or of the run that the user has to act on (exit code 1)."""


def say(msg: str) -> None:
    """A progress line of the pipeline (stderr: stdout is left to the summary)."""
    print(msg, file=sys.stderr, flush=True)


@dataclasses.dataclass
class Run:
    """What every stage needs; built once per process (the fields after `key` by `learn`'s setup)."""

    rd: RunDir
    cfg: LearnConfig
    video: Path
    mode: str  # "maroesl" or "sds"
    gait_hint: str | None
    task_hint: str
    key: jax.Array
    env: Go2Env | None = None  # training env
    eval_env: Go2Env | None = None  # judge and final rollouts: no randomization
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

    def stage(self, name: str, fn: Callable[[], dict]) -> dict:
        so_far = f" | best so far {self.best[0]} ({self.best[1]:.1f})" if self.best else ""
        say(f"[{self.mode}] {name}{so_far}")
        result = self.rd.run_stage(name, fn, log=say)
        score = result.get("best_score")
        if isinstance(score, (int, float)) and (self.best is None or score > self.best[1]):
            self.best = (result.get("best_id"), float(score))
        return result

    def subkey(self, name: str) -> jax.Array:
        """A key per stage name: stages stay reproducible whichever of them a resumed run redoes."""
        salt = int.from_bytes(hashlib.sha256(name.encode()).digest()[:4], "little") & 0x7FFFFFFF
        return jax.random.fold_in(self.key, salt)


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


def load_trained_policy(path: Path):
    """The policy saved in `path` (a PPO policy directory), without its metadata."""
    from maroesl_jax.ppo import load_policy

    return load_policy(str(path))[0]
