"""The offline designer (default): candidate rewards from the video's gait analysis, no VLM.

Round 0: candidate 0 is the reward template for the video's estimated GaitSpec with the
default weights; the others are single changes of it, in an order that spreads them out
(duty factor down/up, stride frequency up/down, swing clearance up/down, and gait-, stability-,
velocity- or smoothness-heavy weights), then pairs of changes once those run out.

In MA-ROESL's phase 2 (DesignContext.fixed_task set) the gait clock and command are those of
the phase-1 data, so stride-frequency changes are left out there.

Later rounds: start from the previous best candidate and read the judge's numbers
(RoundFeedback.metrics): keep what scored and move what failed (wrong foot pattern -> stronger
gait terms and the video's offsets; duty off -> shift the duty target against the error;
falls -> stronger stability terms; too slow/fast -> stronger velocity tracking; no strides ->
stronger gait and velocity terms, higher clearance). Candidate 0 is that moved best; the
others are half-size changes around it.

Everything is deterministic given the seed: the only randomness is a jitter of the change sizes
(and the choice of pairs), drawn from numpy's Generator seeded with (seed, round).
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Callable, Mapping

import numpy as np

from maroesl_jax.gait import GAIT_NAMES, GaitSpec, canonical_gait, GAIT_ALIASES
from maroesl_jax.rewards.templates import DEFAULT_WEIGHTS, RewardWeights, default_weights, reward_source
from maroesl_jax.roles import CandidateReward, DesignContext

# Which template terms each kind of change scales (magnitudes scale, signs stay).
TERM_GROUPS: dict[str, tuple[str, ...]] = {
    "gait": ("gait_contact", "gait_swing_force", "gait_stance_vel"),
    "stability": ("base_height", "orientation", "lin_vel_z", "ang_vel_xy"),
    "velocity": ("tracking_lin_vel", "tracking_ang_vel"),
    "smoothness": ("action_rate", "torques", "joint_limits", "feet_slip"),
}
DUTY_RANGE = (0.2, 0.85)
STRIDE_RANGE = (0.5, 6.0)
CLEARANCE_RANGE = (0.02, 0.2)


@dataclasses.dataclass(frozen=True)
class OfflineDesignerConfig:
    seed: int = 0
    duty_step: float = 0.08  # duty factor change of one variant
    stride_factor: float = 1.2  # stride frequency x/÷ of one variant
    clearance_step: float = 0.03  # m
    weight_factor: float = 1.6  # group weight x of one variant
    jitter: float = 0.2  # change sizes are scaled by U(1 - jitter, 1 + jitter)
    local_scale: float = 0.5  # later rounds: variants around the best are this fraction of a step
    max_moves: int = 2  # later rounds: failures fixed at once in candidate 0 (most urgent first)


@dataclasses.dataclass(frozen=True)
class _Design:
    spec: GaitSpec
    weights: RewardWeights
    notes: tuple[str, ...] = ()

    def with_note(self, note: str) -> "_Design":
        return dataclasses.replace(self, notes=self.notes + (note,))


def _clip(x: float, lo_hi: tuple[float, float]) -> float:
    return float(min(max(x, lo_hi[0]), lo_hi[1]))


def scale_group(weights: RewardWeights, group: str, factor: float) -> RewardWeights:
    return weights.replace(**{t: getattr(weights, t) * factor for t in TERM_GROUPS[group]})


# A change: (name, fn(design, size, cfg) -> design). size is 1 for a full step, plus jitter.
def _duty(sign: float):
    def f(d: _Design, size: float, cfg: OfflineDesignerConfig) -> _Design:
        new = _clip(d.spec.duty + sign * cfg.duty_step * size, DUTY_RANGE)
        return dataclasses.replace(d, spec=dataclasses.replace(d.spec, duty=new)).with_note(
            f"duty {d.spec.duty:.2f} -> {new:.2f}"
        )

    return f


def _stride(sign: float):
    def f(d: _Design, size: float, cfg: OfflineDesignerConfig) -> _Design:
        new = _clip(d.spec.stride_hz * cfg.stride_factor ** (sign * size), STRIDE_RANGE)
        return dataclasses.replace(d, spec=dataclasses.replace(d.spec, stride_hz=new)).with_note(
            f"stride {d.spec.stride_hz:.2f} -> {new:.2f} Hz"
        )

    return f


def _clearance(sign: float):
    def f(d: _Design, size: float, cfg: OfflineDesignerConfig) -> _Design:
        new = _clip(d.spec.foot_clearance + sign * cfg.clearance_step * size, CLEARANCE_RANGE)
        return dataclasses.replace(d, spec=dataclasses.replace(d.spec, foot_clearance=new)).with_note(
            f"clearance {d.spec.foot_clearance:.3f} -> {new:.3f} m"
        )

    return f


def _heavier(group: str):
    def f(d: _Design, size: float, cfg: OfflineDesignerConfig) -> _Design:
        factor = cfg.weight_factor**size
        return dataclasses.replace(d, weights=scale_group(d.weights, group, factor)).with_note(
            f"{group} weights x{factor:.2f}"
        )

    return f


CHANGES: tuple[tuple[str, Callable], ...] = (
    ("duty-", _duty(-1)),
    ("gait+", _heavier("gait")),
    ("stride+", _stride(+1)),
    ("stability+", _heavier("stability")),
    ("duty+", _duty(+1)),
    ("clearance+", _clearance(+1)),
    ("stride-", _stride(-1)),
    ("velocity+", _heavier("velocity")),
    ("clearance-", _clearance(-1)),
    ("smoothness+", _heavier("smoothness")),
)
# Changes of the task alone (the env's gait clock), inert where the task is fixed (phase 2).
TASK_ONLY_CHANGES = ("stride+", "stride-")


def spec_from_hint(hint: str) -> GaitSpec | None:
    """A GaitSpec from words like "pace at 0.8 m/s", or None when no gait is named."""
    words = re.findall(r"[a-z]+", hint.lower())
    gait = next((w for w in words if w in GAIT_NAMES or w in GAIT_ALIASES), None)
    if gait is None:
        return None
    spec = GaitSpec.for_gait(canonical_gait(gait))
    m = re.search(r"(\d+(?:\.\d+)?)\s*m/s", hint)
    return dataclasses.replace(spec, forward_speed=float(m.group(1))) if m else spec


def weights_from_mapping(d: Mapping[str, float] | None) -> RewardWeights:
    if not d:
        return DEFAULT_WEIGHTS
    known = {f.name for f in dataclasses.fields(RewardWeights)}
    return RewardWeights(
        **{k: (bool(v) if k == "clip_at_zero" else float(v)) for k, v in d.items() if k in known}
    )


def weights_to_mapping(w: RewardWeights) -> dict[str, float]:
    return {k: float(v) for k, v in w.terms(include_zero=True).items()}


# A failure: what failed, and the move on the design that answers it.
_Failure = tuple[str, Callable[[_Design], _Design]]


def failures(
    d: _Design, video: GaitSpec, m: Mapping[str, float], cfg: OfflineDesignerConfig
) -> list[tuple[str, Callable[[_Design], _Design]]]:
    """What failed, most urgent first, each with the move that answers it.

    Reads the offline judge's metric names; a metric that is absent is not judged. The order
    follows the SDS/Eureka advice: a robot that does not step or falls must be fixed before
    its foot timing matters.
    """
    stepping = not _has(m, "stepping") or m["stepping"] > 0
    # Urgency order: stepping and falls, then the foot timing, then speed and stride, then height.
    return (
        _survival_failures(m, cfg)
        + _foot_timing_failures(video, m, cfg, stepping)
        + _speed_and_stride_failures(m, cfg, stepping)
        + _height_failures(m, cfg)
    )


def _has(m: Mapping[str, float], *keys: str) -> bool:
    """Whether the judge measured all of `keys` (a metric that is absent is not judged)."""
    return all(k in m for k in keys)


def _survival_failures(m: Mapping[str, float], cfg: OfflineDesignerConfig) -> list[_Failure]:
    """No strides, or falls / a wobbly torso: the failures to fix before anything else."""
    out: list[_Failure] = []
    if _has(m, "stepping") and m["stepping"] <= 0:
        out.append(
            (
                "no strides",
                lambda x: _clearance(+1)(
                    _heavier("velocity")(_heavier("gait")(x, 1.0, cfg), 1.0, cfg), 1.0, cfg
                ).with_note("(no strides: step, and lift the feet)"),
            )
        )
    if (_has(m, "fall_rate") and m["fall_rate"] > 0.1) or (
        _has(m, "score_stability") and m["score_stability"] < 60
    ):
        what = (
            f"falls {m.get('fall_rate', 0.0):.0%} of episodes"
            if m.get("fall_rate", 0.0) > 0.1
            else "wobbly torso"
        )
        out.append(
            (
                what,
                lambda x: _heavier("smoothness")(_heavier("stability")(x, 1.0, cfg), 0.5, cfg).with_note(
                    f"({what})"
                ),
            )
        )
    return out


def _foot_timing_failures(
    video: GaitSpec, m: Mapping[str, float], cfg: OfflineDesignerConfig, stepping: bool
) -> list[_Failure]:
    """The foot pattern (phase offsets) and the duty factor, judged only on a robot that steps."""
    out: list[_Failure] = []
    if stepping and _has(m, "phase_error") and m["phase_error"] > 0.08:

        def fix_pattern(x: _Design) -> _Design:
            if tuple(x.spec.offsets) != tuple(video.offsets):
                x = dataclasses.replace(
                    x, spec=dataclasses.replace(x.spec, name=video.name, offsets=video.offsets)
                ).with_note(f"offsets back to the video's {video.name}")
            return _heavier("gait")(x, 1.0, cfg).with_note(
                f"(foot pattern off by {m['phase_error']:.2f} cycles)"
            )

        out.append(("foot pattern", fix_pattern))
    if stepping and _has(m, "duty", "duty_target") and abs(m["duty"] - m["duty_target"]) > 0.05:

        def fix_duty(x: _Design) -> _Design:
            new = _clip(x.spec.duty - 0.7 * (m["duty"] - m["duty_target"]), DUTY_RANGE)
            return dataclasses.replace(x, spec=dataclasses.replace(x.spec, duty=new)).with_note(
                f"duty target {x.spec.duty:.2f} -> {new:.2f} (measured {m['duty']:.2f} vs {m['duty_target']:.2f})"
            )

        out.append(("duty factor", fix_duty))
    return out


def _speed_and_stride_failures(
    m: Mapping[str, float], cfg: OfflineDesignerConfig, stepping: bool
) -> list[_Failure]:
    """Forward speed off its target, and (on a robot that steps) the stride frequency off the clock."""
    out: list[_Failure] = []
    if _has(m, "forward_speed", "speed_target") and m["speed_target"] > 0:
        ratio = m["forward_speed"] / m["speed_target"]
        if ratio < 0.75 or ratio > 1.33:
            out.append(
                (
                    "forward speed",
                    lambda x: _heavier("velocity")(x, 1.0, cfg).with_note(
                        f"(speed {m['forward_speed']:.2f} m/s vs {m['speed_target']:.2f})"
                    ),
                )
            )
    if (
        stepping
        and _has(m, "stride_hz", "stride_hz_target")
        and m["stride_hz"] > 0
        and abs(math.log(m["stride_hz"] / m["stride_hz_target"])) > math.log(1.15)
    ):
        out.append(
            (
                "stride frequency",
                lambda x: _heavier("gait")(x, 0.5, cfg).with_note(
                    f"(stride {m['stride_hz']:.2f} Hz vs {m['stride_hz_target']:.2f}: follow the clock more)"
                ),
            )
        )
    return out


def _height_failures(m: Mapping[str, float], cfg: OfflineDesignerConfig) -> list[_Failure]:
    """The trunk's mean height off its target."""
    out: list[_Failure] = []
    if _has(m, "height_mean", "height_target") and abs(m["height_mean"] - m["height_target"]) > 0.04:
        out.append(
            (
                "base height",
                lambda x: dataclasses.replace(
                    x, weights=x.weights.replace(base_height=x.weights.base_height * cfg.weight_factor)
                ).with_note(
                    f"base_height x{cfg.weight_factor:.2f} "
                    f"(height {m['height_mean']:.3f} m vs {m['height_target']:.2f})"
                ),
            )
        )
    return out


def move_from_feedback(
    d: _Design, video: GaitSpec, m: Mapping[str, float], cfg: OfflineDesignerConfig
) -> _Design:
    """Keep what scored, move the `max_moves` most urgent failures; note the rest for later rounds."""
    todo = failures(d, video, m, cfg)
    for _, move in todo[: cfg.max_moves]:
        d = move(d)
    if len(todo) > cfg.max_moves:
        d = d.with_note("still to fix: " + ", ".join(name for name, _ in todo[cfg.max_moves :]))
    return d


@dataclasses.dataclass(frozen=True)
class OfflineDesigner:
    """Template-based designer; see the module docstring."""

    config: OfflineDesignerConfig = OfflineDesignerConfig()

    def propose(self, context: DesignContext, k: int) -> list[CandidateReward]:
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        cfg = self.config
        rng = np.random.default_rng([cfg.seed, context.round_index])
        video = context.gait_spec or spec_from_hint(context.task_hint) or GaitSpec()
        source_of_video = (
            "the video's gait estimate"
            if context.gait_spec is not None
            else "the task hint"
            if spec_from_hint(context.task_hint)
            else "the default trot (no gait estimate)"
        )
        prev = context.previous
        if (
            prev is None
            or prev.compile_error
            or (prev.candidate.spec is None and prev.candidate.weights is None)
        ):
            anchor = _Design(
                video,
                default_weights(video),
                (f"{source_of_video}: {_describe(video)}, default weights for its gait",),
            )
            if prev is not None:
                anchor = anchor.with_note(
                    f"(restart: previous best {prev.candidate.id} gave nothing to build on)"
                )
            step = 1.0
        else:
            base = _Design(
                prev.candidate.spec or video,
                weights_from_mapping(prev.candidate.weights),
                (
                    f"around {prev.candidate.id}"
                    + (f" (score {prev.score:.0f})" if prev.score is not None else ""),
                ),
            )
            todo = failures(base, video, prev.metrics, cfg)
            anchor = move_from_feedback(base, video, prev.metrics, cfg)
            if not todo:
                anchor = anchor.with_note("kept as is (nothing failed clearly)")
            step = cfg.local_scale
        if context.fixed_task is not None:  # what the candidate's source lists is what it runs under
            anchor = dataclasses.replace(
                anchor,
                spec=dataclasses.replace(
                    anchor.spec,
                    stride_hz=context.fixed_task.stride_hz,
                    forward_speed=context.fixed_task.forward_speed,
                ),
            )
        designs = [anchor]
        seen = {_source(anchor)}

        def add(d: _Design) -> None:
            if len(designs) < k and _source(d) not in seen:  # a clipped change can repeat a candidate
                seen.add(_source(d))
                designs.append(d)

        if prev is not None and step != 1.0:
            for _, move in todo[cfg.max_moves :]:  # the failures candidate 0 left for later, one each
                add(move(anchor))
        # Under a fixed task a stride change would give a second copy of a reward already proposed.
        changes = [c for c in CHANGES if context.fixed_task is None or c[0] not in TASK_ONLY_CHANGES]
        for j in range(len(changes) + 20 * k):
            if len(designs) == k:
                break
            if j < len(changes):
                picks = [changes[j]]
            else:
                a, b = rng.choice(len(changes), size=2, replace=False)
                picks = [changes[int(a)], changes[int(b)]]
            d = dataclasses.replace(anchor, notes=anchor.notes[:1] if step == 1.0 else anchor.notes)
            for _, change in picks:
                d = change(d, step * float(rng.uniform(1.0 - cfg.jitter, 1.0 + cfg.jitter)), cfg)
            add(d)
        return [self._candidate(context.round_index, i, d) for i, d in enumerate(designs)]

    def _candidate(self, round_index: int, i: int, d: _Design) -> CandidateReward:
        cid = f"r{round_index:02d}-c{i:02d}"
        rationale = f"offline designer, {cid}: " + "; ".join(d.notes)
        return CandidateReward(
            cid, _source(d), rationale, d.spec, weights_to_mapping(d.weights), origin="offline"
        )


def _source(d: _Design) -> str:
    return reward_source(d.spec, d.weights)


def _describe(spec: GaitSpec) -> str:
    return (
        f"{spec.name}, offsets {tuple(round(o, 3) for o in spec.offsets)}, {spec.stride_hz:.2f} Hz, "
        f"duty {spec.duty:.2f}, clearance {spec.foot_clearance:.3f} m"
    )
