"""What the designer and the judge exchange with the rest of the pipeline.

A `Designer` turns a `DesignContext` (video frames, the gait analysis, the `RewardState`
documentation, last round's best candidate and its feedback) into `CandidateReward`s. A
`Judge` turns the demo and one `RolloutSummary` per trained candidate into a `Ranking`.
Both roles have a VLM implementation and an offline one with the same interface (in
maroesl_jax/design/), so the pipeline never knows which it holds. This vocabulary sits below
every package, design included: the phase-2 evaluator (iql) fills RolloutSummaries and takes a
Judge without knowing design.

Images travel as file paths (preferred: the run directory keeps them) or as uint8 arrays
[H, W, 3] in OpenCV's BGR order, as maroesl_jax.video.grid and maroesl_jax.rewards.plots make them.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from typing import Any, Mapping, Protocol, Sequence, Union, runtime_checkable

import numpy as np

from maroesl_jax import fileio
from maroesl_jax.fileio import atomic_write_bytes, atomic_write_text  # noqa: F401 (re-exported)
from maroesl_jax.gait import GaitSpec

ImageLike = Union[str, os.PathLike, np.ndarray]


# --------------------------------------------------------------------------- candidates
@dataclasses.dataclass(frozen=True)
class CandidateReward:
    """One proposed reward.

    id: unique within a run, e.g. "r01-c03" (round 1, candidate 3).
    source: reward source text for `maroesl_jax.rewards.compile_reward`.
    rationale: why the designer proposed it (VLM prose, or the offline designer's recipe).
    spec: the gait the reward aims at, when the designer knows it; the pipeline uses it to
      set the env's gait clock (stride_hz) for this candidate.
    weights: the template weights that produced `source` (offline designer), so the next
      round can move around them.
    origin: "offline", "vlm", or "offline-fallback" (VLM was asked but failed).
    error: None for a usable candidate; otherwise why it failed (compile error after the
      repair round, no code in the reply, ...). Failed candidates are kept for the record.
    """

    id: str
    source: str
    rationale: str = ""
    spec: GaitSpec | None = None
    weights: Mapping[str, float] | None = None
    origin: str = "offline"
    error: str | None = None

    @property
    def ok(self) -> bool:
        return self.error is None

    def to_dict(self) -> dict:
        return {
            "id": self.id,
            "source": self.source,
            "rationale": self.rationale,
            "spec": None if self.spec is None else self.spec.to_dict(),
            "weights": None if self.weights is None else dict(self.weights),
            "origin": self.origin,
            "error": self.error,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "CandidateReward":
        spec = d.get("spec")
        return cls(
            id=str(d["id"]),
            source=str(d.get("source", "")),
            rationale=str(d.get("rationale", "")),
            spec=None if spec is None else GaitSpec.from_dict(spec),
            weights=None if d.get("weights") is None else {k: float(v) for k, v in d["weights"].items()},
            origin=str(d.get("origin", "offline")),
            error=d.get("error"),
        )


# --------------------------------------------------------------------------- context
@dataclasses.dataclass(frozen=True)
class RoundFeedback:
    """The previous round's best candidate and what we learned from it.

    score: the judge's total (0-100) or None when the candidate never trained.
    feedback: the judge's text for the next round.
    metrics: numbers behind the score (measured stride_hz, duty, phase error, falls,
      sub-scores ...), keyed by name; the offline designer reads them.
    component_traces: per reward term, its mean value sampled along training.
    compile_error: set instead of the above when the best candidate failed to compile.
    """

    candidate: CandidateReward
    score: float | None = None
    feedback: str = ""
    metrics: Mapping[str, float] = dataclasses.field(default_factory=dict)
    component_traces: Mapping[str, Sequence[float]] = dataclasses.field(default_factory=dict)
    compile_error: str | None = None


@dataclasses.dataclass(frozen=True)
class DesignContext:
    """Everything a designer may look at in one round.

    env_description: what the robot and the task are (prompt text).
    reward_state_doc: the `RewardState` field table, generated from code.
    task_hint: the user's words, e.g. "trot forward at 0.6 m/s"; may be empty.
    gait_spec / gait_confidence / analysis_text: the video's gait analysis, used as a hint.
    grid: the SDS-style grid of the selected frames; frames: the selected frames themselves.
    previous: last round's best candidate with its feedback; None in round 0.
    round_index: 0 for the first proposal.
    fixed_task: set in MA-ROESL's phase 2, where every candidate is trained offline on the
    phase-1 data and judged under this spec's gait clock and command (those of the data): a
    candidate's own stride frequency or speed then changes nothing.
    """

    env_description: str
    reward_state_doc: str
    task_hint: str = ""
    gait_spec: GaitSpec | None = None
    gait_confidence: float | None = None
    analysis_text: str = ""
    grid: ImageLike | None = None
    frames: tuple[ImageLike, ...] = ()
    previous: RoundFeedback | None = None
    round_index: int = 0
    fixed_task: GaitSpec | None = None

    def next_round(self, previous: RoundFeedback) -> "DesignContext":
        return dataclasses.replace(self, previous=previous, round_index=self.round_index + 1)


# --------------------------------------------------------------------------- rollouts
@dataclasses.dataclass(frozen=True)
class RolloutSummary:
    """What the judge sees of one trained candidate (the pipeline fills it from rollouts).

    contacts: [T, 4] bool foot contacts (FL, FR, RL, RR) of one evaluation rollout.
    dt: control step (s). base_height / roll / pitch: [T] traces (m, rad).
    falls: terminations by falling over `episodes` evaluation episodes.
    forward_speed: mean forward (body x) speed, m/s.
    grid: the rollout's frame grid image, if rendered; contact_plot: a contact-pattern
      image, if the pipeline made one (the VLM judge draws one from `contacts` otherwise).
    keypoint_dtw: motion distance to the demo (evaluation issue), lower is better.
    gait: precomputed `maroesl_jax.rewards.gait_metrics.GaitMetrics`; computed if None.
    """

    candidate_id: str
    contacts: np.ndarray
    dt: float
    base_height: np.ndarray
    roll: np.ndarray
    pitch: np.ndarray
    falls: int = 0
    episodes: int = 1
    forward_speed: float = 0.0
    grid: ImageLike | None = None
    contact_plot: ImageLike | None = None
    keypoint_dtw: float | None = None
    gait: Any = None

    def __post_init__(self):
        contacts = np.asarray(self.contacts)
        if contacts.ndim != 2 or contacts.shape[1] != 4:
            raise ValueError(
                f"RolloutSummary {self.candidate_id!r}: contacts must be [T, 4] (FL, FR, RL, RR), "
                f"got shape {contacts.shape}"
            )
        if not (self.dt > 0 and math.isfinite(self.dt)):
            raise ValueError(
                f"RolloutSummary {self.candidate_id!r}: dt must be a positive number, got {self.dt}"
            )
        if self.episodes < 1 or self.falls < 0 or self.falls > self.episodes:
            raise ValueError(
                f"RolloutSummary {self.candidate_id!r}: need 0 <= falls <= episodes and episodes >= 1, "
                f"got falls={self.falls}, episodes={self.episodes}"
            )
        object.__setattr__(self, "contacts", contacts.astype(bool))
        for name in ("base_height", "roll", "pitch"):
            arr = np.asarray(getattr(self, name), dtype=np.float64).reshape(-1)
            if arr.size == 0:
                raise ValueError(f"RolloutSummary {self.candidate_id!r}: {name} trace is empty")
            object.__setattr__(self, name, arr)


@dataclasses.dataclass(frozen=True)
class DemoReference:
    """The demo as the judge sees it: the video's gait spec and its frame grid."""

    spec: GaitSpec
    grid: ImageLike | None = None
    description: str = ""
    gait_confidence: float | None = None

    @classmethod
    def from_analysis(
        cls, analysis: Any, grid: ImageLike | None = None, description: str = ""
    ) -> "DemoReference":
        """From a `maroesl_jax.video.analysis.VideoAnalysis` (duck-typed: gait_spec, gait_confidence)."""
        return cls(
            spec=analysis.gait_spec,
            grid=grid,
            description=description,
            gait_confidence=getattr(analysis, "gait_confidence", None),
        )


# --------------------------------------------------------------------------- ranking
@dataclasses.dataclass(frozen=True)
class Ranking:
    """The judge's verdict on one round, aligned with the rollouts it was given.

    scores: total score (0-100) per rollout. sub_scores: per rollout {"gait", "stability",
    "similarity"} on 0-100. reasons: per rollout, why it got its score.
    feedback: text for the next round about the best candidate; feedback_by_id: the same
    for every candidate. metrics: per rollout, the numbers behind the scores.
    judge: "offline", "vlm", or "offline-fallback"; fallback_reason says why a VLM verdict
    was replaced.
    """

    candidate_ids: tuple[str, ...]
    scores: tuple[float, ...]
    reasons: tuple[str, ...]
    feedback: str
    sub_scores: tuple[Mapping[str, float], ...] = ()
    feedback_by_id: Mapping[str, str] = dataclasses.field(default_factory=dict)
    metrics: tuple[Mapping[str, float], ...] = ()
    judge: str = "offline"
    fallback_reason: str | None = None

    def __post_init__(self):
        n = len(self.candidate_ids)
        if len(self.scores) != n or len(self.reasons) != n:
            raise ValueError(
                f"Ranking needs one score and one reason per rollout: {n} ids, "
                f"{len(self.scores)} scores, {len(self.reasons)} reasons"
            )
        for name in ("sub_scores", "metrics"):
            if getattr(self, name) and len(getattr(self, name)) != n:
                raise ValueError(f"Ranking.{name} has {len(getattr(self, name))} entries for {n} rollouts")

    def order(self) -> list[int]:
        """Rollout indices from best to worst; ties keep the given order."""
        return sorted(range(len(self.scores)), key=lambda i: (-self.scores[i], i))

    @property
    def best_index(self) -> int:
        if not self.scores:
            raise ValueError("empty Ranking has no best candidate")
        return self.order()[0]

    @property
    def best_id(self) -> str:
        return self.candidate_ids[self.best_index]

    def round_feedback(
        self, candidate: CandidateReward, component_traces: Mapping[str, Sequence[float]] | None = None
    ) -> RoundFeedback:
        """Feedback on `candidate` (usually the best) for the next round's DesignContext."""
        i = self.candidate_ids.index(candidate.id)
        return RoundFeedback(
            candidate=candidate,
            score=float(self.scores[i]),
            feedback=self.feedback_by_id.get(candidate.id, self.feedback if i == self.best_index else ""),
            metrics=dict(self.metrics[i]) if self.metrics else {},
            component_traces=dict(component_traces or {}),
        )

    def to_dict(self) -> dict:
        return {
            "candidate_ids": list(self.candidate_ids),
            "scores": [float(s) for s in self.scores],
            "reasons": list(self.reasons),
            "feedback": self.feedback,
            "sub_scores": [dict(s) for s in self.sub_scores],
            "feedback_by_id": dict(self.feedback_by_id),
            "metrics": [dict(m) for m in self.metrics],
            "judge": self.judge,
            "fallback_reason": self.fallback_reason,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "Ranking":
        return cls(
            candidate_ids=tuple(d["candidate_ids"]),
            scores=tuple(float(s) for s in d["scores"]),
            reasons=tuple(d["reasons"]),
            feedback=str(d.get("feedback", "")),
            sub_scores=tuple(dict(s) for s in d.get("sub_scores", ())),
            feedback_by_id=dict(d.get("feedback_by_id", {})),
            metrics=tuple(dict(m) for m in d.get("metrics", ())),
            judge=str(d.get("judge", "offline")),
            fallback_reason=d.get("fallback_reason"),
        )


# --------------------------------------------------------------------------- roles
@runtime_checkable
class Designer(Protocol):
    def propose(self, context: DesignContext, k: int) -> list[CandidateReward]:
        """Return k candidates (failed ones included, with `error` set)."""
        ...


@runtime_checkable
class Judge(Protocol):
    def rank(self, demo: DemoReference, rollouts: Sequence[RolloutSummary]) -> Ranking:
        """Score every rollout; the result is aligned with `rollouts`."""
        ...


# --------------------------------------------------------------------------- saving
def atomic_write_json(path: str | os.PathLike, obj: Any) -> None:
    fileio.atomic_write_json(path, obj, sort_keys=True)


def save_candidates(path: str | os.PathLike, candidates: Sequence[CandidateReward]) -> None:
    """Write a round's candidates (sources, rationales, failures) as one JSON file."""
    atomic_write_json(path, [c.to_dict() for c in candidates])


def load_candidates(path: str | os.PathLike) -> list[CandidateReward]:
    with open(path, encoding="utf-8") as f:
        return [CandidateReward.from_dict(d) for d in json.load(f)]
