"""Gait metrics from a simulated foot-contact sequence (host-side numpy; rollouts are small).

`gait_metrics(contacts [T, 4], dt)` measures stride frequency, duty factor per leg, the phase
offsets of FR, RL and RR relative to FL (circular means over strides), the aerial fraction, and
the nearest gait class. `gait_match(metrics, spec)` compares them with a GaitSpec.

Phase-offset convention: the GaitSpec one (maroesl_jax/gait.py). A foot with offset o is in
stance while (clock + o) mod 1 < duty, so it touches down when the clock reads -o: a foot whose
touchdown lags FL's by d cycles has relative offset (-d) mod 1. `offsets_rel` are therefore
directly comparable with `GaitSpec.relative_offsets()` and with the class templates.

Steps: discard the first `discard_s` (start-up transient); debounce (runs of stance or swing
shorter than `debounce_s` are flipped, so one-sample contact flicker does not create strides);
touchdowns are 0 -> 1 transitions; the stride period is the median touchdown interval over all
feet; duty = stance fraction over whole FL strides; relative phases from every touchdown of foot j
inside an FL stride; classification by the smallest summed circular distance to the templates,
"unclassified" above `CLASS_TOLERANCE` cycles or when the pattern is not periodic (touchdown
intervals varying by more than 20 %, or fewer than two strides).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from maroesl_jax.gait import FEET, GAIT_OFFSETS, GaitSpec, circular_distance

CLASS_TOLERANCE = 0.3  # summed circular distance (cycles) beyond which no class fits
PERIODIC_TOLERANCE = 0.2  # touchdown intervals within 20 % of the median
MIN_STRIDES = 2
MIN_SAMPLES = 8  # fewer left after the discard: keep the start-up samples
# Score normalisers: an error this large scores 0 in its part.
PHASE_ERROR_SCALE = 0.25  # cycles (mean over FR, RL, RR); 0.25 is a quarter cycle off
DUTY_ERROR_SCALE = 0.25
FREQUENCY_ERROR_SCALE = 0.5  # relative
SCORE_WEIGHTS = (0.6, 0.2, 0.2)  # phase, duty, frequency


def gait_templates() -> dict[str, tuple[float, float, float]]:
    """Class name -> phase offsets of FR, RL, RR relative to FL (GaitSpec convention)."""
    return {name: tuple((o - offs[0]) % 1.0 for o in offs[1:]) for name, offs in GAIT_OFFSETS.items()}


@dataclasses.dataclass(frozen=True)
class GaitMetrics:
    """What a contact sequence shows. Offsets in cycles, [0, 1); duty and fractions in [0, 1]."""

    stride_hz: float
    duty: tuple[float, float, float, float]
    offsets_rel: tuple[float, float, float]  # FR, RL, RR relative to FL
    gait: str  # nearest class in GAIT_OFFSETS, or "unclassified"
    gait_distance: float  # summed circular distance to that class (cycles, 0..1.5)
    aerial_fraction: float  # fraction of time with all four feet in the air
    periodic: bool
    n_strides: int  # complete FL strides analysed
    phase_consistency: float  # mean resultant length of the relative phases (1 = same every stride)
    clearance: tuple[float, float, float, float] | None = None  # median peak swing height per foot, m

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass(frozen=True)
class GaitMatch:
    """How well measured metrics match a GaitSpec. score in [0, 1] (1 = identical)."""

    score: float
    phase_error: float  # mean circular distance of the relative offsets, cycles [0, 0.5]
    duty_error: float  # mean absolute duty difference over the four feet
    frequency_error: float  # |f - f_spec| / f_spec
    class_match: bool  # measured class equals the spec's gait (False for "free" specs)

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


def contacts_from_spec(spec: GaitSpec, duration_s: float, dt: float, phase0: float = 0.0) -> np.ndarray:
    """The ideal contact pattern [T, 4] (bool) of a GaitSpec: stance while (clock + offset) mod 1 < duty."""
    steps = int(round(duration_s / dt))
    clock = phase0 + np.arange(steps) * dt * spec.stride_hz
    foot_phase = np.mod(clock[:, None] + np.asarray(spec.offsets)[None, :], 1.0)
    return foot_phase < spec.duty


def _runs(x: np.ndarray):
    """Run-length encoding of a 1-D bool array: (starts, lengths, values)."""
    change = np.flatnonzero(np.diff(x.astype(np.int8))) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [len(x)]]))
    return starts, lengths, x[starts]


def debounce(contacts: np.ndarray, min_steps: int) -> np.ndarray:
    """Flip interior runs shorter than min_steps: first short swing gaps, then short stance blips."""
    out = contacts.copy()
    if min_steps <= 1:
        return out
    for value in (False, True):
        for j in range(out.shape[1]):
            starts, lengths, values = _runs(out[:, j])
            for k, (st, ln, v) in enumerate(zip(starts, lengths, values)):
                if v == value and ln < min_steps and 0 < k < len(starts) - 1:
                    out[st : st + ln, j] = not value
    return out


def _circular_mean(phases: np.ndarray) -> tuple[float, float]:
    """Circular mean (cycles, [0, 1)) and mean resultant length of phases given in cycles."""
    if phases.size == 0:
        return math.nan, 0.0
    z = np.exp(2j * np.pi * phases).mean()
    return float(np.mod(np.angle(z) / (2 * np.pi), 1.0)), float(abs(z))


def classify(offsets_rel) -> tuple[str, float]:
    """Nearest gait class to relative offsets (FR, RL, RR) and its summed circular distance."""
    if any(not math.isfinite(o) for o in offsets_rel):
        return "unclassified", math.inf
    best, best_d = "unclassified", math.inf
    for name, tmpl in gait_templates().items():
        d = sum(circular_distance(o, t) for o, t in zip(offsets_rel, tmpl))
        if d < best_d:
            best, best_d = name, d
    return (best if best_d <= CLASS_TOLERANCE else "unclassified"), float(best_d)


def _swing_peaks(contacts: np.ndarray, heights: np.ndarray) -> tuple[float, float, float, float]:
    peaks = []
    for j in range(4):
        starts, lengths, values = _runs(contacts[:, j])
        per_swing = [
            heights[st : st + ln, j].max()
            for k, (st, ln, v) in enumerate(zip(starts, lengths, values))
            if not v and 0 < k < len(starts) - 1
        ]
        peaks.append(float(np.median(per_swing)) if per_swing else math.nan)
    return tuple(peaks)  # type: ignore[return-value]


def gait_metrics(
    contacts, dt: float, foot_heights=None, discard_s: float = 1.0, debounce_s: float = 0.03
) -> GaitMetrics:
    """Gait metrics of a contact sequence.

    contacts: [T, 4] bool (or 0/1), feet FL, FR, RL, RR, at the control rate.
    dt: seconds per sample. foot_heights: optional [T, 4] foot heights (m) for the clearance.
    discard_s: start-up time to ignore (kept when fewer than MIN_SAMPLES would remain).
    debounce_s: shorter stance/swing runs are noise.
    """
    c = np.asarray(contacts)
    if c.ndim != 2 or c.shape[1] != 4:
        raise ValueError(f"contacts must be [T, 4] (feet {', '.join(FEET)}), got shape {c.shape}")
    if not dt > 0:
        raise ValueError(f"dt must be positive seconds per sample, got {dt}")
    c = c.astype(bool)
    if c.shape[0] < 2:
        raise ValueError(
            f"contacts hold {c.shape[0]} samples; gait metrics need a sequence (seconds of rollout)"
        )
    skip = int(round(discard_s / dt))
    if c.shape[0] - skip < MIN_SAMPLES:
        skip = 0  # too short to drop the start-up; such a short sequence is rarely periodic anyway
    c = debounce(c[skip:], int(math.ceil(debounce_s / dt - 1e-9)))
    heights = None if foot_heights is None else np.asarray(foot_heights, dtype=np.float64)[skip:]
    if heights is not None and heights.shape != c.shape:
        raise ValueError(f"foot_heights must match contacts, shape {c.shape}; got {heights.shape}")

    touchdowns = [np.flatnonzero(c[1:, j] & ~c[:-1, j]) + 1 for j in range(4)]
    intervals = [np.diff(td) for td in touchdowns]
    pooled = np.concatenate(intervals) if any(len(i) for i in intervals) else np.array([])
    period = float(np.median(pooled)) if pooled.size else math.nan
    fl = touchdowns[0]
    n_strides = max(len(fl) - 1, 0)

    window = slice(fl[0], fl[-1]) if n_strides >= 1 else slice(0, len(c))
    duty = tuple(float(x) for x in c[window].mean(axis=0))
    aerial = float((~c[window].any(axis=1)).mean())

    offsets, consistency = [], []
    for j in (1, 2, 3):
        phases = []
        for a, b in zip(fl[:-1], fl[1:]):
            tds = touchdowns[j][(touchdowns[j] >= a) & (touchdowns[j] < b)]
            phases.extend((a - tds) / (b - a))  # lag -> GaitSpec offset: (-lag) mod 1
        mean, r = _circular_mean(np.mod(np.asarray(phases, dtype=np.float64), 1.0))
        offsets.append(mean)
        consistency.append(r)

    periodic = bool(
        n_strides >= MIN_STRIDES
        and pooled.size
        and all(len(i) >= 1 for i in intervals)
        and np.mean(np.abs(pooled - period) <= PERIODIC_TOLERANCE * period) >= 0.75
        and all(abs(np.median(i) - period) <= PERIODIC_TOLERANCE * period for i in intervals)
    )
    gait, distance = classify(offsets)
    if not periodic:
        gait = "unclassified"
    return GaitMetrics(
        stride_hz=float(1.0 / (period * dt)) if math.isfinite(period) and period > 0 else 0.0,
        duty=duty,  # type: ignore[arg-type]
        offsets_rel=tuple(offsets),  # type: ignore[arg-type]
        gait=gait,
        gait_distance=distance,
        aerial_fraction=aerial,
        periodic=periodic,
        n_strides=n_strides,
        phase_consistency=float(np.mean(consistency)),
        clearance=None if heights is None else _swing_peaks(c, heights),
    )


def gait_match(metrics: GaitMetrics, spec: GaitSpec) -> GaitMatch:
    """Compare measured metrics with a spec; score = weighted parts, 0 when not periodic."""
    target = spec.relative_offsets()
    if any(not math.isfinite(o) for o in metrics.offsets_rel):
        phase_err = 0.5
    else:
        phase_err = float(np.mean([circular_distance(o, t) for o, t in zip(metrics.offsets_rel, target)]))
    duty_err = float(np.mean(np.abs(np.asarray(metrics.duty) - spec.duty)))
    freq_err = abs(metrics.stride_hz - spec.stride_hz) / spec.stride_hz
    parts = (
        max(0.0, 1.0 - phase_err / PHASE_ERROR_SCALE),
        max(0.0, 1.0 - duty_err / DUTY_ERROR_SCALE),
        max(0.0, 1.0 - freq_err / FREQUENCY_ERROR_SCALE),
    )
    score = float(sum(w * p for w, p in zip(SCORE_WEIGHTS, parts))) if metrics.periodic else 0.0
    return GaitMatch(
        score=score,
        phase_error=phase_err,
        duty_error=duty_err,
        frequency_error=float(freq_err),
        class_match=metrics.gait == spec.name,
    )


def gait_match_score(metrics: GaitMetrics, spec: GaitSpec) -> float:
    """gait_match(...).score: 1 for a perfect match, 0 for no periodic gait or a wrong one."""
    return gait_match(metrics, spec).score
