"""The offline judge (default): ranks rollouts by numbers, no VLM needed.

Three sub-scores on 0-100, as the VLM judge is asked for:
- gait: the measured foot-contact pattern against the video's GaitSpec, with the reward
  issue's `gait_match` (relative phase offsets, duty factor, stride frequency; 0 unless periodic).
- stability: falls per episode, base-height level and variance, roll/pitch variance and tilt.
- similarity: keypoint DTW to the demo when the evaluation has it, plus forward-speed match;
  without DTW, the speed match and the phase match stand in.

Two gates keep degenerate policies at the bottom whatever their sub-scores: the total is
scaled by (1 - fall_penalty * fall_rate), so a policy that falls in every episode scores low
even if its feet follow the right pattern; and by still_factor when the robot takes no
strides, so standing still (perfectly stable) cannot win.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Sequence

import numpy as np

from maroesl_jax.gait import FEET, GaitSpec
from maroesl_jax.roles import DemoReference, Ranking, RolloutSummary


@dataclasses.dataclass(frozen=True)
class OfflineJudgeConfig:
    weight_gait: float = 0.4
    weight_stability: float = 0.2
    weight_similarity: float = 0.4
    phase_tolerance: float = 0.25  # mean phase error (cycles) at which the similarity's phase part is 0
    height_std_sigma: float = 0.04  # m
    height_level_sigma: float = 0.08  # m, mean height vs the spec's base height
    attitude_std_sigma: float = 0.12  # rad, RMS of the roll and pitch standard deviations
    tilt_sigma: float = 0.35  # rad, mean tilt magnitude
    speed_sigma_min: float = 0.25  # m/s; the speed tolerance is max(this, half the target)
    dtw_scale: float = 1.0  # DTW distance giving exp(-1); set to the evaluation's units
    fall_penalty: float = 0.9  # total *= 1 - fall_penalty * falls / episodes
    still_factor: float = 0.25  # total *= this when the robot takes no strides
    min_liftoffs_per_s: float = 0.5  # per foot; below this a foot is not stepping


def _gait_metrics(contacts: np.ndarray, dt: float) -> Any:
    from maroesl_jax.rewards.gait_metrics import gait_metrics  # the reward issue's metric

    return gait_metrics(contacts, dt)


def liftoffs_per_second(contacts: np.ndarray, dt: float) -> np.ndarray:
    """Per foot, how often it leaves the ground (contact True -> False), per second."""
    c = np.asarray(contacts, dtype=bool)
    if c.shape[0] < 2:
        return np.zeros(4)
    lift = (c[:-1] & ~c[1:]).sum(axis=0)
    return lift / (c.shape[0] * dt)


def _finite(x: Any, default: float = float("nan")) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return default
    return v if math.isfinite(v) else default


def measure(r: RolloutSummary, spec: GaitSpec, cfg: OfflineJudgeConfig) -> dict[str, float]:
    """Every number the scores are made of, for one rollout (NaN-free: unknowns are left out)."""
    from maroesl_jax.rewards.gait_metrics import gait_match

    gm = r.gait if r.gait is not None else _gait_metrics(r.contacts, r.dt)
    match = gait_match(gm, spec)
    lifts = liftoffs_per_second(r.contacts, r.dt)
    stepping = bool(np.all(lifts >= cfg.min_liftoffs_per_s)) and gm.stride_hz > 0
    offs = np.asarray(gm.offsets_rel, dtype=np.float64)
    m: dict[str, float] = {
        "stepping": float(stepping),
        "periodic": float(bool(gm.periodic)),
        "gait_match": float(match.score),
        "stride_hz": float(gm.stride_hz) if stepping else 0.0,
        "stride_hz_target": spec.stride_hz,
        "duty": float(np.mean(gm.duty)),
        "duty_target": spec.duty,
        "phase_error": float(match.phase_error) if stepping else 0.5,
        "duty_error": float(match.duty_error),
        "frequency_error": float(match.frequency_error),
        "class_match": float(match.class_match),
        "liftoffs_per_s": float(np.mean(lifts)),
        "falls": float(r.falls),
        "episodes": float(r.episodes),
        "fall_rate": r.falls / r.episodes,
        "height_mean": float(np.mean(r.base_height)),
        "height_std": float(np.std(r.base_height)),
        "height_target": spec.base_height,
        "roll_std": float(np.std(r.roll)),
        "pitch_std": float(np.std(r.pitch)),
        "tilt_mean": float(np.mean(np.hypot(r.roll, r.pitch))),
        "forward_speed": float(r.forward_speed),
        "speed_target": spec.forward_speed,
        "gait_distance": _finite(gm.gait_distance),
    }
    for foot, o in zip(FEET[1:], offs):
        m[f"offset_{foot}"] = _finite(o)
    if r.keypoint_dtw is not None and math.isfinite(r.keypoint_dtw):
        m["keypoint_dtw"] = float(r.keypoint_dtw)
    return {k: v for k, v in m.items() if not math.isnan(v)}


def score(m: dict[str, float], cfg: OfflineJudgeConfig) -> dict[str, float]:
    """Sub-scores and the gated total (0-100) from `measure`'s numbers."""
    stepping = m["stepping"] > 0
    # gait: the reward issue's gait_match score (phase 0.6, duty 0.2, frequency 0.2; 0 unless periodic)
    gait = 100.0 * m["gait_match"] if stepping else 0.0
    phase = max(0.0, 1.0 - m["phase_error"] / cfg.phase_tolerance) if stepping else 0.0

    posture = np.mean(
        [
            math.exp(-((m["height_std"] / cfg.height_std_sigma) ** 2)),
            math.exp(-(((m["height_mean"] - m["height_target"]) / cfg.height_level_sigma) ** 2)),
            math.exp(-((math.hypot(m["roll_std"], m["pitch_std"]) / cfg.attitude_std_sigma) ** 2)),
            math.exp(-((m["tilt_mean"] / cfg.tilt_sigma) ** 2)),
        ]
    )
    stability = 100.0 * (1.0 - m["fall_rate"]) * float(posture)

    v_tol = max(cfg.speed_sigma_min, 0.5 * abs(m["speed_target"]))
    speed = math.exp(-(((m["forward_speed"] - m["speed_target"]) / v_tol) ** 2))
    if "keypoint_dtw" in m:
        similarity = 100.0 * (0.7 * math.exp(-m["keypoint_dtw"] / cfg.dtw_scale) + 0.3 * speed)
    else:
        similarity = 100.0 * (0.5 * speed + 0.5 * phase)

    w = cfg.weight_gait + cfg.weight_stability + cfg.weight_similarity
    blended = (
        cfg.weight_gait * gait + cfg.weight_stability * stability + cfg.weight_similarity * similarity
    ) / w
    total = blended * (1.0 - cfg.fall_penalty * m["fall_rate"]) * (1.0 if stepping else cfg.still_factor)
    return {
        "gait": gait,
        "stability": stability,
        "similarity": similarity,
        "total": total,
        "phase_match": 100 * phase,
        "speed_match": 100 * speed,
    }


def _offsets(m: dict[str, float]) -> str | None:
    """'FR/RL/RR phase a/b/c' after FL, or None: `measure` leaves them out when the feet do not step periodically."""
    if not any(f"offset_{f}" in m for f in FEET[1:]):
        return None
    return "FR/RL/RR phase " + "/".join(
        f"{m[f'offset_{f}']:.2f}" if f"offset_{f}" in m else "-" for f in FEET[1:]
    )


def reason(m: dict[str, float], s: dict[str, float]) -> str:
    """One line of the sub-scores `score` gave and the `measure` metrics behind them (Ranking.reasons)."""
    dtw = f"{m['keypoint_dtw']:.3g}" if "keypoint_dtw" in m else "n/a"
    offs = _offsets(m)
    phase = (
        f"{offs} vs target, mean error {m['phase_error']:.3f} cycles"
        if offs and m["stepping"] > 0
        else "foot phases not measured: no periodic stepping"
    )
    return (
        f"gait {s['gait']:.0f}/100 ({phase}; "
        f"duty {m['duty']:.2f} vs {m['duty_target']:.2f}; "
        f"{m['stride_hz']:.2f} Hz vs {m['stride_hz_target']:.2f} Hz); "
        f"stability {s['stability']:.0f}/100 (falls {m['falls']:.0f}/{m['episodes']:.0f}; height "
        f"{m['height_mean']:.3f}+-{m['height_std']:.3f} m vs {m['height_target']:.2f}; roll/pitch std "
        f"{m['roll_std']:.3f}/{m['pitch_std']:.3f} rad); similarity {s['similarity']:.0f}/100 (speed "
        f"{m['forward_speed']:.2f} vs {m['speed_target']:.2f} m/s; keypoint DTW {dtw}); "
        f"total {s['total']:.1f}/100"
    )


def _advice(m: dict[str, float], s: dict[str, float], spec: GaitSpec) -> str:
    """Feedback in a VLM judge's words: what to keep, what to change, with the numbers."""
    keep, change = [], []
    if m["stepping"] <= 0:
        change.append(
            "the robot takes no real strides (it stands or shuffles): reward foot contacts that follow "
            "the gait clock s.gait_phase and reward forward velocity"
        )
    else:
        if m["phase_error"] > 0.08:
            target = "/".join(f"{o:.2f}" for o in spec.relative_offsets())
            got = f"{_offsets(m)} cycles after FL" if _offsets(m) else "foot phases unmeasured"
            change.append(
                f"the feet do not follow the {spec.name} pattern ({got}, target {target}): strengthen the "
                "contact-timing term"
            )
        else:
            keep.append(f"the {spec.name} foot pattern (phase error {m['phase_error']:.2f} cycles)")
        d_err = m["duty"] - m["duty_target"]
        if abs(d_err) > 0.06:
            change.append(
                f"feet stay on the ground {'too long' if d_err > 0 else 'too briefly'} "
                f"(duty {m['duty']:.2f}, target {m['duty_target']:.2f})"
            )
        ratio = m["stride_hz"] / m["stride_hz_target"] if m["stride_hz"] > 0 else 0.0
        if ratio and abs(math.log(ratio)) > math.log(1.15):
            change.append(
                f"strides are too {'fast' if ratio > 1 else 'slow'} ({m['stride_hz']:.2f} Hz, "
                f"target {m['stride_hz_target']:.2f} Hz)"
            )
    if m["falls"] > 0:
        change.append(
            f"it fell in {m['falls']:.0f} of {m['episodes']:.0f} episodes: strengthen the upright and "
            "base-height terms and penalise abrupt actions"
        )
    elif s["stability"] >= 70:
        keep.append("a stable torso with no falls")
    if abs(m["height_mean"] - m["height_target"]) > 0.05:
        change.append(
            f"the base is {'too low' if m['height_mean'] < m['height_target'] else 'too high'} "
            f"({m['height_mean']:.3f} m, target {m['height_target']:.2f} m)"
        )
    if math.hypot(m["roll_std"], m["pitch_std"]) > 0.1:
        change.append(f"the torso rocks (roll std {m['roll_std']:.3f}, pitch std {m['pitch_std']:.3f} rad)")
    v_tol = max(0.15, 0.25 * abs(m["speed_target"]))
    if abs(m["forward_speed"] - m["speed_target"]) > v_tol:
        change.append(f"forward speed is {m['forward_speed']:.2f} m/s, target {m['speed_target']:.2f} m/s")
    elif m["stepping"] > 0:
        keep.append(f"the forward speed ({m['forward_speed']:.2f} m/s)")
    text = (
        f"Score {s['total']:.0f}/100 (gait {s['gait']:.0f}, stability {s['stability']:.0f}, "
        f"similarity {s['similarity']:.0f})."
    )
    if keep:
        text += " Keep: " + "; ".join(keep) + "."
    if change:
        text += " Change: " + "; ".join(change) + "."
    return text


@dataclasses.dataclass(frozen=True)
class OfflineJudge:
    """Numeric judge; deterministic, cheap, and the VLM judge's fallback."""

    config: OfflineJudgeConfig = OfflineJudgeConfig()

    def rank(self, demo: DemoReference, rollouts: Sequence[RolloutSummary]) -> Ranking:
        if not rollouts:
            raise ValueError("the judge needs at least one rollout")
        ids = tuple(r.candidate_id for r in rollouts)
        if len(set(ids)) != len(ids):
            raise ValueError(f"rollout candidate ids must be unique, got {list(ids)}")
        metrics, subs, reasons, advice = [], [], [], {}
        for r in rollouts:
            m = measure(r, demo.spec, self.config)
            s = score(m, self.config)
            m.update({f"score_{k}": v for k, v in s.items()})
            metrics.append(m)
            subs.append({k: s[k] for k in ("gait", "stability", "similarity")})
            reasons.append(reason(m, s))
            advice[r.candidate_id] = _advice(m, s, demo.spec)
        scores = tuple(float(m["score_total"]) for m in metrics)
        best = min(range(len(ids)), key=lambda i: (-scores[i], i))
        return Ranking(
            candidate_ids=ids,
            scores=scores,
            reasons=tuple(reasons),
            feedback=advice[ids[best]],
            sub_scores=tuple(subs),
            feedback_by_id=advice,
            metrics=tuple(metrics),
            judge="offline",
        )
