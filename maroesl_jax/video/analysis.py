"""Gait analysis from a side-view clip: no VLM, no pose model, only optical flow.

After camera compensation, flow is (close to) zero on everything that stands still in the
world: the background and the feet in stance. What moves is the body (steadily) and the
swinging limbs (fast). Inside the moving subject's box (tracked per frame pair):

- the lower front and lower rear quarters give F(t) and R(t): the mean flow magnitude there,
  high while that end's legs swing (the front is the end the body moves towards);
- the trunk above gives the body's vertical velocity V(t), its pitch rate P(t) (front half
  minus rear half) and its forward velocity.

Body motion names the family, because it follows from how the legs load the body: a pronk
flies (large vertical excursion, once per stride), a bound pitches (large front-vs-rear
excursion, once per stride), and the level gaits (trot, pace, walk) bob twice per stride, so
their stride is half the bobbing frequency. Limb phases confirm and split: F and R are in
phase in a pronk and anti-phase in a bound; trot and pace move both ends together at the half
stride (a walk alternates them), and at the stride itself the near fore- and hind-leg are
anti-phase in a trot and in phase in a pace. That last cue exists only as far as near and
far legs look different, so trot vs pace may come out as "symmetric" (see `classify_gait`).
The stride frequency is then refined on the harmonics of F and R.
"""

from __future__ import annotations

import dataclasses
import math
import os
from typing import Sequence

import cv2
import numpy as np
from scipy import ndimage

from maroesl_jax.gait import GAIT_OFFSETS, GaitSpec, canonical_gait
from maroesl_jax.video import flow as flowlib
from maroesl_jax.video import io as vio
from maroesl_jax.video import selection as sel

GAIT_CLASSES = ("trot", "pace", "bound", "pronk", "walk", "gallop", "symmetric", "unknown")
# Search range of the dominant limb frequency (Hz): the half stride of a fast trot reaches ~10 Hz.
MIN_LIMB_HZ = 0.8
MAX_LIMB_HZ = 12.0
# The measured speed (body lengths/s) becomes the Go2's forward_speed at the same relative pace.
GO2_BODY_LENGTH_M = 0.553     # tail of the trunk to the nose (go2_facts: trunk box + head)
GO2_SPEED_RANGE = (0.1, 1.5)  # m/s


# ----------------------------------------------------------------------------- subject

@dataclasses.dataclass(frozen=True)
class SubjectTrack:
    """Box of the moving subject per flow pair, in small-grid cells: x0, y0, x1, y1 [T-1, 4].

    The box size is constant over the clip (a side view keeps the body size); its centre
    follows the subject. found: pairs where a moving blob was detected.
    """

    boxes: np.ndarray
    found: np.ndarray
    width: float
    height: float
    core_width: float   # median width of the trunk blob (cells), for the body length


def _moving_blob(mag: np.ndarray, min_px: float):
    """Boxes (x0, y0, x1, y1) of the moving subject in one coarse flow magnitude map.

    Returns (core, full): core is the thick moving region with the most motion (the trunk,
    after a morphological opening that drops thin residues such as a horizon line or
    texture specks); full adds the thin parts (legs) attached to it nearby. None if nothing moves.
    """
    mask = (mag > _motion_threshold(mag, min_px)).astype(np.uint8)
    if mask.sum() < 4:
        return None
    core_mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, labels, stats, _ = cv2.connectedComponentsWithStats(core_mask)
    if n <= 1:
        return None
    energy = ndimage.sum(mag, labels, index=np.arange(1, n))
    j = 1 + int(np.argmax(energy))
    x, y, w, h, _ = stats[j]
    core = (float(x), float(y), float(x + w), float(y + h))
    # Attach the thin parts: original-mask components touching the core, inside a window
    # reaching a body height below (legs) and a little to the sides.
    gh, gw = mag.shape
    wx0, wx1 = max(0, int(x - 0.15 * w)), min(gw, int(x + w + 0.15 * w) + 1)
    wy0, wy1 = max(0, int(y - 0.2 * h)), min(gh, int(y + 2.0 * h) + 1)
    win = mask[wy0:wy1, wx0:wx1]
    n2, lab2 = cv2.connectedComponents(win)
    touching = np.unique(lab2[(labels[wy0:wy1, wx0:wx1] == j) & (win > 0)])
    keep = np.isin(lab2, touching[touching > 0])
    ys, xs = np.nonzero(keep)
    if len(xs) == 0:
        return core, core
    full = (float(xs.min() + wx0), float(ys.min() + wy0), float(xs.max() + wx0 + 1), float(ys.max() + wy0 + 1))
    return core, full


def track_subject(small_flows: np.ndarray, min_px: float = 0.5, smooth: int = 9) -> SubjectTrack:
    """Follow the moving subject through the coarse compensated flows [T-1, h, w, 2]."""
    mag = np.sqrt((small_flows.astype(np.float32) ** 2).sum(-1))
    n = len(mag)
    core, full = np.full((n, 4), np.nan), np.full((n, 4), np.nan)
    for k in range(n):
        boxes = _moving_blob(mag[k], min_px)
        if boxes is not None:
            core[k], full[k] = boxes
    found = ~np.isnan(core[:, 0])
    if found.sum() < max(3, n // 5):
        return SubjectTrack(boxes=full, found=found, width=float("nan"), height=float("nan"),
                            core_width=float("nan"))
    # Stance legs stand still, so single-pair boxes are often short of the whole body; a high
    # percentile of the sizes is the body, and the centre/bottom are median-filtered in time.
    core_width = float(np.nanmedian(core[:, 2] - core[:, 0]))
    width = min(float(np.nanpercentile(full[:, 2] - full[:, 0], 75)), 1.5 * core_width)
    height = float(np.nanpercentile(full[:, 3] - full[:, 1], 75))
    idx = np.arange(n)
    cx = np.interp(idx, idx[found], ((core[:, 0] + core[:, 2]) / 2)[found])
    bottom = np.interp(idx, idx[found], full[:, 3][found])
    win = max(1, min(smooth, n) | 1)
    cx = ndimage.median_filter(cx, win, mode="nearest")
    bottom = ndimage.median_filter(bottom, win, mode="nearest")
    boxes = np.stack([cx - width / 2, bottom - height, cx + width / 2, bottom], axis=1)
    return SubjectTrack(boxes=boxes, found=found, width=width, height=height, core_width=core_width)


def motion_pattern_features(small_flows: np.ndarray, track: SubjectTrack, size=(16, 8)) -> np.ndarray:
    """[T, w*h] per-frame flow-magnitude pattern inside the subject's box, resampled to a
    fixed grid and centred on the clip mean: which parts of the body move, independent of
    where the body is in the image. Frame i averages the pairs (i-1, i) and (i, i+1), like
    the frame scores."""
    n, gh, gw = small_flows.shape[:3]
    mag = np.sqrt((small_flows ** 2).sum(-1))
    out = np.zeros((n, size[0] * size[1]), np.float32)
    for k in range(n):
        x0, y0, x1, y1 = track.boxes[k]
        xa, xb = int(np.clip(np.floor(x0), 0, gw - 1)), int(np.clip(np.ceil(x1), 1, gw))
        ya, yb = int(np.clip(np.floor(y0), 0, gh - 1)), int(np.clip(np.ceil(y1), 1, gh))
        crop = mag[k, ya:max(yb, ya + 1), xa:max(xb, xa + 1)]
        out[k] = cv2.resize(crop, size, interpolation=cv2.INTER_AREA).ravel()
    frames = np.empty((n + 1, out.shape[1]), np.float32)
    frames[0], frames[-1] = out[0], out[-1]
    frames[1:-1] = 0.5 * (out[:-1] + out[1:])
    # Centre on the clip's mean pattern: the steadily moving trunk is common to all frames and
    # would make every pair look alike; what differs is which limbs move.
    return frames - frames.mean(axis=0, keepdims=True)


# ----------------------------------------------------------------------------- signals

@dataclasses.dataclass(frozen=True)
class LimbSignals:
    """Per-pair motion signals of the subject, resampled to a uniform `fps` grid.

    front / rear: mean compensated flow magnitude in the lower front / rear quarter (px/frame).
    vertical: upward velocity of the body (px/frame). pitch: upward velocity of the trunk's
    front half minus its rear half (px/frame; a bound pitches, a trot stays level). forward: body velocity along the image
    x axis (px/frame, + is rightwards). direction: +1 rightwards, -1 leftwards, 0 unknown.
    """

    t: np.ndarray
    front: np.ndarray
    rear: np.ndarray
    vertical: np.ndarray
    pitch: np.ndarray
    forward: np.ndarray
    direction: int
    fps: float


LEG_FRACTION = 0.55  # lower share of a side-view quadruped's box taken by the legs


def _motion_threshold(mag: np.ndarray, min_px: float) -> float:
    med = float(np.median(mag))
    return max(min_px, med + 5.0 * 1.4826 * float(np.median(np.abs(mag - med))))


def _highpass(x: np.ndarray, fps: float, seconds: float = 2.0) -> np.ndarray:
    """Remove drifts slower than ~1 / seconds (pan-speed changes, the subject's approach)."""
    win = max(3, int(round(seconds * fps)) | 1)
    return x - ndimage.uniform_filter1d(x, win, mode="nearest")


def limb_signals(summary: flowlib.FlowSummary, track: SubjectTrack, pair_times: np.ndarray,
                 fps: float, min_px: float = 0.5) -> LimbSignals:
    """F, R, V and body velocity per pair (see LimbSignals), from the coarse compensated flows.

    Limb signals are the leg-region motion minus the residual motion of the background at
    the same rows (what camera compensation left over), then high-passed. Body velocity is
    the median flow of the moving cells of the upper (trunk) region.
    """
    small = summary.small_flows
    n, gh, gw = small.shape[:3]
    vert, fwd = np.full(n, np.nan), np.full(n, np.nan)
    right, left = np.zeros(n), np.zeros(n)
    up_right, up_left = np.full(n, np.nan), np.full(n, np.nan)
    for k in range(n):
        x0, y0, x1, y1 = track.boxes[k]
        xa, xb = int(np.clip(round(x0), 0, gw - 1)), int(np.clip(round(x1), 1, gw))
        ya, yb = int(np.clip(round(y0), 0, gh - 1)), int(np.clip(round(y1), 1, gh))
        xm = int(np.clip(round((x0 + x1) / 2), xa + 1, max(xa + 1, xb - 1)))
        yl = int(np.clip(round(y1 - LEG_FRACTION * (y1 - y0)), ya + 1, max(ya + 1, yb - 1)))
        mag_all = np.sqrt((small[k] ** 2).sum(-1))
        legs = mag_all[yl:yb]
        outside = np.concatenate([legs[:, :xa].ravel(), legs[:, xb:].ravel()])
        floor = float(np.median(outside)) if outside.size >= 8 else 0.0
        right[k] = float(legs[:, xm:xb].mean()) - floor if xb > xm else 0.0
        left[k] = float(legs[:, xa:xm].mean()) - floor if xm > xa else 0.0
        body = small[k, ya:yl, xa:xb]
        moving = mag_all[ya:yl, xa:xb] > _motion_threshold(mag_all, min_px)
        if moving.sum() >= 2:
            vert[k] = -float(np.median(body[..., 1][moving]))
            fwd[k] = float(np.median(body[..., 0][moving]))
            split = xm - xa
            mr, ml = moving[:, split:], moving[:, :split]
            if mr.sum() >= 2 and ml.sum() >= 2:
                up_right[k] = -float(np.median(body[:, split:, 1][mr]))
                up_left[k] = -float(np.median(body[:, :split, 1][ml]))
    fwd, vert, up_right, up_left = (_fill_gaps(x) for x in (fwd, vert, up_right, up_left))
    speed = float(np.median(fwd))
    direction = 1 if speed > 0.15 else (-1 if speed < -0.15 else 0)
    front_raw, rear_raw = (left, right) if direction < 0 else (right, left)
    pitch = (up_left - up_right) if direction < 0 else (up_right - up_left)
    t, sig = vio.resample_uniform(pair_times, np.stack([front_raw, rear_raw, vert, fwd, pitch], 1), fps)
    return LimbSignals(t=t, front=_highpass(sig[:, 0], fps), rear=_highpass(sig[:, 1], fps),
                       vertical=sig[:, 2], pitch=sig[:, 4], forward=sig[:, 3], direction=direction, fps=fps)


def _fill_gaps(x: np.ndarray) -> np.ndarray:
    """Linear interpolation over NaNs (zeros if nothing is known)."""
    ok = ~np.isnan(x)
    if ok.sum() < 2:
        return np.zeros_like(x)
    idx = np.arange(len(x))
    return np.interp(idx, idx[ok], x[ok])


# ----------------------------------------------------------------------------- spectra

def power_spectrum(x: np.ndarray, fps: float, pad: int = 16):
    """(freqs, power, complex spectrum) of a Hann-windowed, mean-removed signal."""
    x = np.asarray(x, dtype=np.float64)
    x = x - x.mean()
    n = len(x)
    spec = np.fft.rfft(x * np.hanning(n), n * pad)
    return np.fft.rfftfreq(n * pad, 1.0 / fps), np.abs(spec) ** 2, spec


def _peak_near(freqs, power, f0, rel_tol=0.12):
    """(frequency, power) of the highest spectral sample within f0 * (1 +- rel_tol)."""
    band = (freqs >= f0 * (1 - rel_tol)) & (freqs <= f0 * (1 + rel_tol))
    if not band.any():
        return f0, 0.0
    i = np.flatnonzero(band)[np.argmax(power[band])]
    return float(freqs[i]), float(power[i])


def _phase_at(x: np.ndarray, f: float, fps: float) -> complex:
    t = np.arange(len(x)) / fps
    w = np.hanning(len(x))
    return complex(np.sum((x - x.mean()) * w * np.exp(-2j * np.pi * f * t)))


def _refine_stride(signals: Sequence[np.ndarray], fps: float, f0: float, harmonics=(1, 2, 3, 4)) -> float:
    """Stride frequency near f0 maximising the summed power of its harmonics in all signals."""
    cands = np.linspace(f0 * 0.88, f0 * 1.12, 121)
    spectra = []
    for s in signals:
        fr, p, _ = power_spectrum(s, fps, pad=32)
        spectra.append((fr, p / (p.max() + 1e-12)))
    best, best_score = f0, -1.0
    nyq = fps / 2
    for f in cands:
        score = 0.0
        for fr, p in spectra:
            for h in harmonics:
                if h * f < nyq * 0.95:
                    score += np.interp(h * f, fr, p) / h
        if score > best_score:
            best, best_score = float(f), score
    return best


# ----------------------------------------------------------------------------- gait class

@dataclasses.dataclass(frozen=True)
class GaitEvidence:
    """The numbers the class and stride decisions rest on (reported for transparency).

    limb_hz: dominant frequency of the front/rear limb signals F, R.
    vertical_hz / vertical_peak: dominant frequency of the body's vertical velocity and the
      share of its power there (a pronk rises once per stride; every other gait's body bobs
      once per stance of a leg pair: twice per stride).
    pitch_hz / pitch_peak: the same for the pitch signal (a bound pitches once per stride).
    vertical_bl / pitch_bl: peak-to-peak vertical / front-minus-rear excursion, body lengths.
    phase_at_stride / phase_at_half: R relative to F (cycles; 0 in phase, 0.5 anti-phase) at
      the symmetric-gait stride and at its double, clarity_at_stride: how clearly F and R show
      that stride (0..1). phase_pronk / phase_bound: F vs R phase at those classes' strides.
    stride_symmetric / stride_pronk / stride_bound: the stride each reading implies (Hz).
    """

    limb_hz: float
    vertical_hz: float
    vertical_peak: float
    pitch_hz: float
    pitch_peak: float
    vertical_bl: float
    pitch_bl: float
    stride_symmetric: float
    stride_pronk: float
    stride_bound: float
    phase_at_stride: float
    phase_at_half: float
    clarity_at_stride: float
    phase_pronk: float
    phase_bound: float

    def to_dict(self) -> dict:
        return {k: round(float(v), 4) for k, v in dataclasses.asdict(self).items()}


@dataclasses.dataclass(frozen=True)
class GaitEstimate:
    gait: str                    # one of GAIT_CLASSES
    gait_confidence: float
    stride_hz: float
    stride_confidence: float
    probabilities: dict          # class -> probability
    evidence: GaitEvidence


def _pair_phase(a: np.ndarray, b: np.ndarray, f: float, fps: float):
    """(phase of b relative to a in cycles [0, 1), magnitude share in [0, 1])."""
    pa, pb = _phase_at(a, f, fps), _phase_at(b, f, fps)
    phase = (np.angle(pb) - np.angle(pa)) / (2 * np.pi) % 1.0
    return float(phase), float(min(abs(pa), abs(pb)) / (max(abs(pa), abs(pb)) + 1e-12))


def _dominant(x: np.ndarray, fps: float, lo: float, hi: float) -> tuple[float, float]:
    """(frequency of the highest spectral peak in [lo, hi], share of band power within +-8 % of it)."""
    fr, p, _ = power_spectrum(x, fps)
    band = (fr >= lo) & (fr <= hi)
    if not band.any() or p[band].sum() <= 0:
        return lo, 0.0
    f = float(fr[band][np.argmax(p[band])])
    near = band & (np.abs(fr - f) <= 0.08 * f)
    return f, float(p[near].sum() / p[band].sum())


def _excursion(velocity: np.ndarray, fps: float, slowest_hz: float) -> float:
    """Typical peak-to-peak displacement (px) of a velocity signal over cycles faster than
    slowest_hz: integrate, remove the running mean over one slow cycle, take the 5-95 % range."""
    z = np.cumsum(velocity - np.median(velocity))
    z = z - ndimage.uniform_filter1d(z, max(3, int(round(fps / max(slowest_hz, 1e-3)))), mode="nearest")
    return float(np.percentile(z, 95) - np.percentile(z, 5))


def _comb_share(signals, fps: float, f0: float, lo: float, hi: float) -> float:
    """Share of the signals' band power lying on the harmonics of f0 (+-6 %)."""
    num = den = 0.0
    for x in signals:
        fr, p, _ = power_spectrum(x, fps)
        band = (fr >= lo) & (fr <= hi)
        comb = np.zeros_like(band)
        for h in range(1, int(hi / f0) + 1):
            comb |= np.abs(fr - h * f0) <= 0.08 * f0
        num += float(p[band & comb].sum())
        den += float(p[band].sum())
    return num / den if den > 0 else 0.0


# Decision thresholds (body lengths, spectral shares), from the physics of the gaits and
# checked on the synthetic clips (tests/test_video_gait.py):
VERTICAL_BL_MIN = 0.09   # a pronk's flight lifts the body ~0.15-0.3 BL; trots bob ~0.03 BL
PITCH_BL_MIN = 0.045     # a bound's nose/tail swing ~0.08 BL apart; level gaits < 0.03 BL
PEAK_MIN = 0.25          # a body-motion spectrum this concentrated has a usable period
TROT_PACE_SHARE = 0.75   # below this share of trot+pace, report "symmetric"
PERIODICITY_MIN = 0.25   # below this the clip shows no stride


def gait_evidence(sig: LimbSignals, body_length_px: float) -> GaitEvidence:
    """Measure everything the classifier needs (see GaitEvidence)."""
    fps = sig.fps
    hi = min(MAX_LIMB_HZ, 0.45 * fps)
    lo = MIN_LIMB_HZ
    fr, pf, _ = power_spectrum(sig.front, fps)
    _, pr, _ = power_spectrum(sig.rear, fps)
    band = (fr >= lo) & (fr <= hi)
    combined = pf / (pf[band].max() + 1e-12) + pr / (pr[band].max() + 1e-12)
    limb_hz = float(fr[band][np.argmax(combined[band])])
    vert = _highpass(sig.vertical, fps)
    pitch_sig = _highpass(sig.pitch, fps)
    v_hz, v_peak = _dominant(vert, fps, lo, hi)
    p_hz, p_peak = _dominant(pitch_sig, fps, lo / 2, hi)
    # Candidate strides per reading of the body motion; the limb spectrum is the fallback.
    stride_sym = v_hz / 2 if v_peak >= PEAK_MIN else limb_hz / 2
    stride_pronk = v_hz if v_peak >= PEAK_MIN else limb_hz
    stride_bound = p_hz if p_peak >= PEAK_MIN else limb_hz
    slowest = max(lo / 2, 0.5 * min(stride_sym, stride_pronk, stride_bound))
    vertical_bl = _excursion(sig.vertical, fps, slowest) / max(body_length_px, 1e-6)
    pitch_bl = _excursion(sig.pitch, fps, slowest) / max(body_length_px, 1e-6)
    phase1, coh1 = _pair_phase(sig.front, sig.rear, stride_sym, fps)
    phase2, _ = _pair_phase(sig.front, sig.rear, 2 * stride_sym, fps)
    _, p1 = _peak_near(fr, pf + pr, stride_sym, 0.06)
    _, p2 = _peak_near(fr, pf + pr, 2 * stride_sym, 0.06)
    ratio = p1 / (p2 + 1e-12)
    clarity = min(1.0, 2.0 * coh1) * _sigmoid((ratio - 0.08) / 0.03)
    phase_pronk, _ = _pair_phase(sig.front, sig.rear, stride_pronk, fps)
    phase_bound, _ = _pair_phase(sig.front, sig.rear, stride_bound, fps)
    return GaitEvidence(limb_hz=limb_hz, vertical_hz=v_hz, vertical_peak=v_peak, pitch_hz=p_hz,
                        pitch_peak=p_peak, vertical_bl=vertical_bl, pitch_bl=pitch_bl,
                        stride_symmetric=stride_sym, stride_pronk=stride_pronk, stride_bound=stride_bound,
                        phase_at_stride=phase1, phase_at_half=phase2, clarity_at_stride=clarity,
                        phase_pronk=phase_pronk, phase_bound=phase_bound)


def _sigmoid(x: float) -> float:
    return 1.0 / (1.0 + math.exp(-max(-60.0, min(60.0, x))))


def _anti(phase: float) -> float:
    """0 for in-phase, 1 for anti-phase (phase in cycles)."""
    return 0.5 * (1.0 - math.cos(2 * math.pi * phase))


def classify_gait(ev: GaitEvidence) -> tuple[dict, dict]:
    """Class probabilities and the stride frequency each class implies.

    Body motion says which family: a pronk flies (large vertical excursion, once per stride),
    a bound pitches (large front-vs-rear excursion, once per stride), everything else stays
    level and bobs twice per stride. Limb phases confirm and split: pronk F/R in phase, bound
    anti-phase; among the level gaits, trot and pace move front and rear ends together at the
    half stride (a walk alternates them), and at the stride itself the near fore- and hind-leg
    are anti-phase in a trot and in phase in a pace, which is visible only as far as near and
    far legs look different (`clarity_at_stride`).
    Returns ({class: probability}, {class: stride_hz}).
    """
    fly = _sigmoid((ev.vertical_bl - VERTICAL_BL_MIN) / 0.02)
    pitch = _sigmoid((ev.pitch_bl - PITCH_BL_MIN) / 0.012) * (1.0 - fly)  # a flight's tilt is not a bound
    level = (1.0 - fly) * (1.0 - pitch)
    in_half = 1.0 - _anti(ev.phase_at_half)
    anti_stride = 0.5 + ev.clarity_at_stride * (_anti(ev.phase_at_stride) - 0.5)
    scores = {
        "pronk": fly * (1.0 - _anti(ev.phase_pronk)),
        "bound": pitch * _anti(ev.phase_bound),
        "trot": level * in_half * anti_stride,
        "pace": level * in_half * (1.0 - anti_stride),
        "walk": level * (1.0 - in_half),
    }
    total = sum(scores.values())
    if total <= 1e-9:
        probs = {k: 0.2 for k in scores}
    else:
        probs = {k: v / total for k, v in scores.items()}
    strides = {"pronk": ev.stride_pronk, "bound": ev.stride_bound, "trot": ev.stride_symmetric,
               "pace": ev.stride_symmetric, "walk": ev.stride_symmetric}
    return probs, strides


def estimate_gait(sig: LimbSignals, body_length_px: float, gait_hint: str | None = None) -> GaitEstimate:
    """Gait class, stride frequency and their confidences from the limb signals.

    body_length_px: body length in the flow's pixels (scales the vertical/pitch evidence).
    gait_hint: a user-given class; it replaces the class but the stride stays measured.
    """
    ev = gait_evidence(sig, body_length_px)
    probs, strides = classify_gait(ev)
    best = max(probs, key=probs.get)
    gait, conf = best, probs[best]
    pair = probs["trot"] + probs["pace"]
    if best in ("trot", "pace") and pair > 0.5 and conf / pair < TROT_PACE_SHARE:
        # The symmetric family is clear but trot vs pace is not (a side view hides which
        # legs pair up when near and far legs look alike): say so.
        gait, conf = "symmetric", pair
    stride = _refine_stride([sig.front, sig.rear], sig.fps, strides[best])
    hi = min(MAX_LIMB_HZ, 0.45 * sig.fps)
    periodicity = _comb_share([sig.front, sig.rear, _highpass(sig.vertical, sig.fps)], sig.fps, stride,
                              MIN_LIMB_HZ / 2, hi)
    stride_conf = float(np.clip(periodicity, 0.0, 1.0))
    if periodicity < PERIODICITY_MIN:
        gait, conf = "unknown", 1.0 - periodicity
    if gait_hint is not None:
        gait, conf = canonical_gait(gait_hint), 1.0
    probs = {k: round(float(v), 4) for k, v in probs.items()}
    return GaitEstimate(gait=gait, gait_confidence=float(conf), stride_hz=float(stride),
                        stride_confidence=stride_conf, probabilities=probs, evidence=ev)


# ----------------------------------------------------------------------------- top level

@dataclasses.dataclass(frozen=True)
class VideoAnalysis:
    """Everything the designer and the judge need from the user's clip."""

    path: str
    gait_spec: GaitSpec
    gait: str
    gait_confidence: float
    gait_probabilities: dict
    gait_from_hint: bool
    stride_hz: float
    stride_confidence: float
    speed_body_lengths_per_s: float | None
    direction: str
    frames_motion: tuple[int, ...]
    frames_uniform: tuple[int, ...]
    motion_scores: tuple[float, ...]
    selection_reasons: tuple[str, ...]
    n_frames: int
    fps: float
    n_corrupt: int
    duration_s: float
    camera_moving_fraction: float
    evidence: dict
    frame_size: tuple[int, int]

    def to_json_dict(self) -> dict:
        """JSON-ready dict. `gait` is always one of trot, pace, bound, pronk, walk, gallop,
        unknown (a "symmetric" result reports the spec's best guess there and says so in
        `gait_class`)."""
        gait = self.gait if self.gait != "symmetric" else self.gait_spec.name
        return dict(
            video=self.path, gait=gait, gait_class=self.gait, gait_confidence=round(self.gait_confidence, 4),
            gait_probabilities=self.gait_probabilities, gait_from_hint=self.gait_from_hint,
            stride_hz=round(self.stride_hz, 4), stride_confidence=round(self.stride_confidence, 4),
            speed_body_lengths_per_s=(None if self.speed_body_lengths_per_s is None
                                      else round(self.speed_body_lengths_per_s, 4)),
            direction=self.direction, gait_spec=self.gait_spec.to_dict(),
            frames_motion=list(self.frames_motion), frames_uniform=list(self.frames_uniform),
            motion_scores=[round(s, 5) for s in self.motion_scores],
            selection_reasons=list(self.selection_reasons),
            n_frames=self.n_frames, fps=round(self.fps, 4), n_corrupt=self.n_corrupt,
            duration_s=round(self.duration_s, 4), camera_moving_fraction=round(self.camera_moving_fraction, 4),
            frame_size=list(self.frame_size), evidence=self.evidence)


@dataclasses.dataclass(frozen=True)
class AnalysisConfig:
    flow: flowlib.FarnebackParams = flowlib.FarnebackParams()
    camera: flowlib.CameraMotionConfig = flowlib.CameraMotionConfig()
    selection: sel.SelectionConfig = sel.SelectionConfig()
    small_side: int = 128


def analyze_clip(clip: vio.VideoClip, k: int = 16, gait_hint: str | None = None,
                 config: AnalysisConfig = AnalysisConfig()):
    """Analyse a decoded clip. Returns (VideoAnalysis, FlowSummary) — the summary feeds figures."""
    if gait_hint is not None:
        gait_hint = canonical_gait(gait_hint)
    summary = flowlib.summarize_flow(clip.gray(), clip.frame_intervals(), config.flow, config.camera,
                                     config.small_side)
    frame_scores = sel.frame_scores_from_pairs(summary.pair_scores)
    k_eff = min(k, clip.n_frames)
    pair_times = 0.5 * (clip.times[1:] + clip.times[:-1])
    track = track_subject(summary.small_flows)
    features = motion_pattern_features(summary.small_flows, track) if np.isfinite(track.width) else None
    motion = sel.select_motion_frames(frame_scores, k_eff, config.selection, features)
    uniform = sel.uniform_indices(clip.n_frames, k_eff)

    cell = clip.size[0] / summary.small_flows.shape[2]          # working px per small-grid cell
    if not np.isfinite(track.width):
        est = None
    else:
        sig = limb_signals(summary, track, pair_times, clip.fps)
        body_speed = float(np.median(sig.forward))
        body_len_cells = body_length_cells(summary.small_flows, track, sig.direction, body_speed)
        body_len_px = (body_len_cells or 0.6 * track.width) * cell
        est = estimate_gait(sig, body_len_px, gait_hint)
    if est is None:
        gait = gait_hint or "unknown"
        spec_name = gait_hint or "trot"
        spec = GaitSpec.for_gait(spec_name)
        analysis_fields = dict(gait=gait, gait_confidence=1.0 if gait_hint else 0.0, gait_probabilities={},
                               stride_hz=spec.stride_hz, stride_confidence=0.0,
                               speed_body_lengths_per_s=None, direction="unknown", evidence={})
    else:
        spec_name = est.gait if est.gait in GAIT_OFFSETS else _spec_fallback(est)
        stride = float(np.clip(est.stride_hz, 0.1, 10.0))
        speed_bl = None
        direction = {1: "left_to_right", -1: "right_to_left", 0: "unknown"}[sig.direction]
        if body_len_cells is not None:
            speed_bl = abs(body_speed) * clip.fps / body_len_px
        overrides = {"stride_hz": stride}
        if speed_bl is not None:
            # Same body lengths per second on the Go2, within what a Go2 gait can command.
            overrides["forward_speed"] = round(float(np.clip(speed_bl * GO2_BODY_LENGTH_M, *GO2_SPEED_RANGE)), 3)
        spec = GaitSpec.for_gait(spec_name, **overrides)
        analysis_fields = dict(gait=est.gait, gait_confidence=est.gait_confidence,
                               gait_probabilities=est.probabilities, stride_hz=stride,
                               stride_confidence=est.stride_confidence,
                               speed_body_lengths_per_s=speed_bl, direction=direction,
                               evidence=est.evidence.to_dict())
    analysis = VideoAnalysis(
        path=clip.path, gait_spec=spec, gait_from_hint=gait_hint is not None,
        frames_motion=tuple(int(i) for i in motion.indices),
        frames_uniform=tuple(int(i) for i in uniform),
        motion_scores=tuple(float(s) for s in frame_scores),
        selection_reasons=tuple(motion.reasons), n_frames=clip.n_frames, fps=clip.fps,
        n_corrupt=clip.n_corrupt, duration_s=clip.duration,
        camera_moving_fraction=float(np.mean(summary.camera_moving)),
        frame_size=clip.size, **analysis_fields)
    return analysis, summary


def _spec_fallback(est: GaitEstimate) -> str:
    """GaitSpec name for "symmetric"/"unknown" results: the likeliest concrete gait."""
    probs = {k: v for k, v in est.probabilities.items() if k in GAIT_OFFSETS}
    return max(probs, key=probs.get) if probs else "trot"


def body_length_cells(small_flows: np.ndarray, track: SubjectTrack, direction: int,
                      body_speed: float) -> float | None:
    """Body length along the direction of travel, in small-grid cells.

    Flow is spatially smeared (Farneback windows, pyramid levels), so the moving blob is wider
    than the body. The trunk moves rigidly, so its flow profile along x is the body's extent
    blurred by the smear; its full width at half the trunk speed is the body length.
    Needs a moving body (|speed| >= 0.3 px/frame); None otherwise.
    """
    if direction == 0 or abs(body_speed) < 0.3:
        return None
    widths = []
    gw = small_flows.shape[2]
    for k in range(len(small_flows)):
        x0, y0, x1, y1 = track.boxes[k]
        ya = int(max(0, round(y0)))
        yb = int(max(ya + 1, round(y0 + 0.45 * (y1 - y0))))
        profile = direction * small_flows[k, ya:yb, :, 0].mean(axis=0)
        c = int(np.clip(round((x0 + x1) / 2), 0, gw - 1))
        level = 0.5 * abs(body_speed)
        if profile[c] <= level:
            continue
        above = profile > level
        lo = c
        while lo > 0 and above[lo - 1]:
            lo -= 1
        hi = c
        while hi < gw - 1 and above[hi + 1]:
            hi += 1
        widths.append(hi - lo + 1)
    if len(widths) < 3:
        return None
    return float(np.median(widths))


def analyze_video(path: str | os.PathLike, k: int = 16, gait_hint: str | None = None,
                  start: float | None = None, end: float | None = None,
                  crop: tuple[int, int, int, int] | None = None,
                  config: AnalysisConfig = AnalysisConfig(), max_side: int = vio.DEFAULT_MAX_SIDE) -> VideoAnalysis:
    """Read, select frames and estimate the gait of one clip (see VideoAnalysis)."""
    clip = vio.read_video(path, start=start, end=end, crop=crop, max_side=max_side)
    return analyze_clip(clip, k=k, gait_hint=gait_hint, config=config)[0]
