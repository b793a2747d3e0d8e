"""Gait analysis from a side-view clip: no VLM, no pose model, only images and optical flow.

1. Optical flow on the whole frame (flow.summarize_flow), with the camera's own motion removed
   by a RANSAC fit: it scores frames for the designer and finds the moving subject.
2. The subject's box per frame (video.subject): its silhouette against a background model when
   the camera stands still and the subject moves on (on frames stabilized onto one canvas where
   the camera sways or turns a little); with a camera that follows it, the corners that move
   against the background (flow.moving_corners_box); else the flow blobs. A floor reflection
   under the feet is cut off the box (video.reflection). Only the frames in which the subject is
   inside the picture count (clips often end with it walking out).
3. The legs' motion relative to the trunk, in a window that follows the subject at the clip's
   best resolution (video.limbs), and the body's rise and pitch against the background.
4. Stride and class from those (video.gait_read), and the forward speed in body lengths/s,
   mapped to the Go2 and clamped to what it does in that gait.
"""

from __future__ import annotations

import dataclasses
import os

import cv2
import numpy as np
from scipy import ndimage

from maroesl_jax.gait import GAIT_OFFSETS, GaitSpec, canonical_gait
from maroesl_jax.video import flow as flowlib
from maroesl_jax.video import shadow as shadowlib
from maroesl_jax.video import gait_read, limbs, reflection, subject
from maroesl_jax.video import io as vio
from maroesl_jax.video import selection as sel

GAIT_CLASSES = gait_read.GAIT_CLASSES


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
    core_width: float  # median width of the trunk blob (cells), for the body length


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
    full = (
        float(xs.min() + wx0),
        float(ys.min() + wy0),
        float(xs.max() + wx0 + 1),
        float(ys.max() + wy0 + 1),
    )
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
        return SubjectTrack(
            boxes=full, found=found, width=float("nan"), height=float("nan"), core_width=float("nan")
        )
    # Stance legs stand still, so single-pair boxes are often short of the whole body; a high
    # percentile of the sizes is the body, and the centre/bottom are median-filtered in time.
    core_width = float(np.nanmedian(core[:, 2] - core[:, 0]))
    width = min(float(np.nanpercentile(full[:, 2] - full[:, 0], 75)), 1.5 * core_width)
    height = float(np.nanpercentile(full[:, 3] - full[:, 1], 75))
    boxes = subject.steady_boxes((core[:, 0] + core[:, 2]) / 2, full[:, 3], found, width, height, smooth)
    return SubjectTrack(boxes=boxes, found=found, width=width, height=height, core_width=core_width)


def motion_pattern_features(small_flows: np.ndarray, track: SubjectTrack, size=(16, 8)) -> np.ndarray:
    """[T, w*h] per-frame flow-magnitude pattern inside the subject's box, resampled to a
    fixed grid and centred on the clip mean: which parts of the body move, independent of
    where the body is in the image. Frame i averages the pairs (i-1, i) and (i, i+1), like
    the frame scores."""
    n, gh, gw = small_flows.shape[:3]
    mag = np.sqrt((small_flows**2).sum(-1))
    out = np.zeros((n, size[0] * size[1]), np.float32)
    for k in range(n):
        x0, y0, x1, y1 = track.boxes[k]
        xa, xb = int(np.clip(np.floor(x0), 0, gw - 1)), int(np.clip(np.ceil(x1), 1, gw))
        ya, yb = int(np.clip(np.floor(y0), 0, gh - 1)), int(np.clip(np.ceil(y1), 1, gh))
        crop = mag[k, ya : max(yb, ya + 1), xa : max(xb, xa + 1)]
        out[k] = cv2.resize(crop, size, interpolation=cv2.INTER_AREA).ravel()
    frames = np.empty((n + 1, out.shape[1]), np.float32)
    frames[0], frames[-1] = out[0], out[-1]
    frames[1:-1] = 0.5 * (out[:-1] + out[1:])
    # Centre on the clip's mean pattern: the steadily moving trunk is common to all frames and
    # would make every pair look alike; what differs is which limbs move.
    return frames - frames.mean(axis=0, keepdims=True)


# ----------------------------------------------------------------------------- signals


@dataclasses.dataclass(frozen=True)
class BodySignals:
    """Per-pair motion of the subject's trunk against the background, resampled to a uniform
    `fps` grid.

    vertical: upward velocity of the body (px/frame). pitch: upward velocity of the trunk's
    front half minus its rear half (px/frame; a bound pitches, a trot stays level). forward: body
    velocity along the image x axis (px/frame, + is rightwards). direction: +1 rightwards,
    -1 leftwards, 0 unknown.
    """

    t: np.ndarray
    vertical: np.ndarray
    pitch: np.ndarray
    forward: np.ndarray
    direction: int
    fps: float


LEG_FRACTION = 0.55  # lower share of a side-view quadruped's box taken by the legs


def _motion_threshold(mag: np.ndarray, min_px: float) -> float:
    med = float(np.median(mag))
    return max(min_px, med + 5.0 * 1.4826 * float(np.median(np.abs(mag - med))))


def body_signals(
    summary: flowlib.FlowSummary, track: SubjectTrack, pair_times: np.ndarray, fps: float, min_px: float = 0.5
) -> BodySignals:
    """Body velocity, rise and pitch per pair (see BodySignals), from the coarse compensated
    flows: the median flow of the moving cells of the box above the legs, and of its halves."""
    small = summary.small_flows
    n, gh, gw = small.shape[:3]
    vert, fwd = np.full(n, np.nan), np.full(n, np.nan)
    up_right, up_left = np.full(n, np.nan), np.full(n, np.nan)
    for k in range(n):
        x0, y0, x1, y1 = track.boxes[k]
        xa, xb = int(np.clip(round(x0), 0, gw - 1)), int(np.clip(round(x1), 1, gw))
        ya, yb = int(np.clip(round(y0), 0, gh - 1)), int(np.clip(round(y1), 1, gh))
        xm = int(np.clip(round((x0 + x1) / 2), xa + 1, max(xa + 1, xb - 1)))
        yl = int(np.clip(round(y1 - LEG_FRACTION * (y1 - y0)), ya + 1, max(ya + 1, yb - 1)))
        mag_all = np.sqrt((small[k] ** 2).sum(-1))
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
    pitch = (up_left - up_right) if direction < 0 else (up_right - up_left)
    t, sig = vio.resample_uniform(pair_times, np.stack([vert, fwd, pitch], 1), fps)
    return BodySignals(
        t=t, vertical=sig[:, 0], pitch=sig[:, 2], forward=sig[:, 1], direction=direction, fps=fps
    )


def _fill_gaps(x: np.ndarray) -> np.ndarray:
    """Linear interpolation over NaNs (zeros if nothing is known)."""
    ok = ~np.isnan(x)
    if ok.sum() < 2:
        return np.zeros_like(x)
    idx = np.arange(len(x))
    return np.interp(idx, idx[ok], x[ok])


# ----------------------------------------------------------------------------- top level

# Working size of the frames the legs are measured in; the whole-frame flow runs at FLOW_SIDE.
ANALYSIS_MAX_SIDE = 640
FLOW_SIDE = 320
# A subject box counts as in the picture while this share of its width is inside the frame.
INSIDE_SHARE = 0.8
# The legs are read over at most this long a stretch (a long clip adds time, not evidence).
LEG_SECONDS = 8.0
NO_MOTION_PX = 0.05  # mean flow (px/frame) below which a clip has no usable motion
# The gait is clear enough to train on without asking: class probability at least this.
CLEAR_CONFIDENCE = 0.6
FEET_FOUND = 0.8  # share of pairs whose mask shows both feet, to read them
STABILIZED_FOUND = 0.6  # share of frames with a silhouette on the stabilized canvas to trust it
GO2_BODY_LENGTH_M = 0.553  # tail of the trunk to the nose (go2_facts: trunk box + head)
# Forward speeds (m/s) the Go2 can be asked for in each gait: the templates' tracking rewards
# and the trained policies of benchmarks/RESULTS.md cover these; a bound or a pronk much faster
# than ~1 m/s is beyond a 15 kg robot with 0.2 m legs, whatever the animal in the clip did.
GO2_GAIT_SPEED = {
    "trot": (0.2, 1.2),
    "pace": (0.2, 1.0),
    "bound": (0.3, 1.0),
    "pronk": (0.1, 0.6),
    "walk": (0.1, 0.6),
    "gallop": (0.5, 1.5),
}


class GaitUnclearError(vio.VideoError):
    """The clip shows no gait that can be read with confidence (and none was given)."""

    def __init__(self, path, message: str):
        super().__init__(path, "gait_unclear", message)


@dataclasses.dataclass(frozen=True)
class VideoAnalysis:
    """Everything the designer and the judge need from the user's clip.

    subject: how the subject was found ("silhouette", "stabilized silhouette", "moving corners",
    "flow" or "none"); subject_frames: the
    first and last frame (exclusive) in which it is inside the picture, the part the gait is
    read from. notes: plain-language remarks on the clip (repeated frames dropped, subject
    leaving the picture, speed clamped, ...)."""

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
    subject: str = "none"
    subject_frames: tuple[int, int] = (0, 0)
    n_repeats: int = 0
    notes: tuple[str, ...] = ()
    camera_travels: bool = False

    def gait_is_clear(self) -> bool:
        """A concrete gait at CLEAR_CONFIDENCE or more, read where the body's own motion was
        seen (a --gait hint always is). The body's rise and pitch tell a pronk from a pace and a
        bound from a trot, and only a still camera's silhouette shows them: a camera that moves
        or follows the subject leaves its own motion in them or hides them (120 random-view renders
        at 7cffcd0: readings at 0.6 or more were right 8 times in 19 without the body seen, 12 in 16
        with it; a tracking shot's parallax read a bound pronk 0.66)."""
        return self.gait_from_hint or (
            self.gait in GAIT_OFFSETS
            and self.gait_confidence >= CLEAR_CONFIDENCE
            and not self.camera_travels
            and self.body_seen()
        )

    def body_seen(self) -> bool:
        """Whether the gait was read from a still camera's silhouette (LegEvidence.body_seen)."""
        return bool(self.evidence.get("body_seen", False))

    def peak_motion_px(self) -> float:
        """The largest mean optical flow of a frame pair (px/frame); 0 for no pairs."""
        scores = np.asarray(self.motion_scores, np.float64)
        return float(np.nanmax(scores)) if scores.size and np.isfinite(scores).any() else 0.0

    def shows_motion(self) -> bool:
        """Whether anything in the clip moves enough to read (NO_MOTION_PX)."""
        return self.peak_motion_px() >= NO_MOTION_PX

    def no_motion_message(self) -> str:
        return (
            f"{self.path}: the video shows no motion (largest mean optical flow {self.peak_motion_px():.3f} "
            "px/frame); give a clip in which the animal or robot moves, or trim it to the moving part"
        )

    def to_json_dict(self) -> dict:
        """JSON-ready dict. `gait` is one of trot, pace, bound, pronk, walk, gallop, unknown."""
        return dict(
            video=self.path,
            gait=self.gait,
            gait_class=self.gait,
            gait_confidence=round(self.gait_confidence, 4),
            gait_clear=self.gait_is_clear(),
            gait_probabilities=self.gait_probabilities,
            gait_from_hint=self.gait_from_hint,
            stride_hz=round(self.stride_hz, 4),
            stride_confidence=round(self.stride_confidence, 4),
            speed_body_lengths_per_s=(
                None if self.speed_body_lengths_per_s is None else round(self.speed_body_lengths_per_s, 4)
            ),
            direction=self.direction,
            gait_spec=self.gait_spec.to_dict(),
            frames_motion=list(self.frames_motion),
            frames_uniform=list(self.frames_uniform),
            motion_scores=[round(s, 5) for s in self.motion_scores],
            selection_reasons=list(self.selection_reasons),
            n_frames=self.n_frames,
            fps=round(self.fps, 4),
            n_corrupt=self.n_corrupt,
            n_repeats=self.n_repeats,
            duration_s=round(self.duration_s, 4),
            camera_moving_fraction=round(self.camera_moving_fraction, 4),
            camera_travels=self.camera_travels,
            frame_size=list(self.frame_size),
            subject=self.subject,
            subject_frames=list(self.subject_frames),
            notes=list(self.notes),
            evidence=self.evidence,
        )


def unclear_gait_message(a: VideoAnalysis) -> str:
    """Why `learn` stops on this clip, and what to do instead."""
    return (
        f"the offline designer trains the gait the video analysis reads, and {unclear_gait_reason(a)}; nothing "
        f"was trained. Say which gait the clip shows with --gait GAIT (trot, pace, bound, pronk, walk; the "
        f"stride and speed stay measured), or let a VLM read the frames with --designer vlm --vlm-config FILE. "
        f"`maroesl analyze VIDEO --figure OUT.png` shows what the analysis saw and why"
    )


def unclear_gait_reason(a: VideoAnalysis) -> str:
    """What the analysis read and why that is not clear enough to train without asking."""
    ranked = sorted(a.gait_probabilities.items(), key=lambda kv: -kv[1])
    best = ranked[0][0] if ranked else None
    others = ", ".join(f"{k} {v:.2f}" for k, v in ranked if k != a.gait and v >= 0.05)
    if a.gait not in GAIT_OFFSETS:
        read = f"it found no steady gait ({a.gait}" + (f"; likeliest {best}" if best else "") + ")"
    else:
        read = f"it reads '{a.gait}' with confidence {a.gait_confidence:.2f}" + (
            f" (then {others})" if others else ""
        )
    confident = a.gait in GAIT_OFFSETS and a.gait_confidence >= CLEAR_CONFIDENCE
    if confident and a.camera_travels:
        why = (
            ", but the camera travels with the subject, and through its parallax the body's rise and pitch "
            "that tell the gaits apart are not the body's alone, so it does not train that without asking"
        )
    elif confident and not a.body_seen():
        why = (
            ", but the camera moves or follows the subject (or no still background showed it whole), so the "
            "body's own rise and pitch that tell the gaits apart were not seen, and it does not train that "
            "without asking"
        )
    else:
        why = f", below the {CLEAR_CONFIDENCE:.2f} needed to train without asking"
    return read + why


@dataclasses.dataclass(frozen=True)
class AnalysisConfig:
    flow: flowlib.FarnebackParams = flowlib.FarnebackParams()
    camera: flowlib.CameraMotionConfig = flowlib.CameraMotionConfig()
    selection: sel.SelectionConfig = sel.SelectionConfig()
    small_side: int = 128
    flow_side: int = FLOW_SIDE
    plain_floor: bool = True
    """Narrow the flow's subject boxes on a plain floor (video.shadow). The likeness features
    (evaluation.likeness) keep the flow's boxes: they compare a clip and a rollout whose boxes may
    come from different sources (a still camera's silhouette, a tracking camera's flow), and
    narrowing only the flow's put those further apart."""


@dataclasses.dataclass(frozen=True)
class SubjectView:
    """Where the subject is: boxes [T-1, 4] per flow pair in working px, how they were found,
    and the frames [a, b) in which it is inside the picture."""

    boxes: np.ndarray
    source: str
    frames: tuple[int, int]
    camera_moving: float = 0.0
    reflection_cut: float | None = None  # share of the box height kept above a floor reflection
    feet: np.ndarray | None = None  # [b - a - 1, 2] right and left feet heights on a plain floor (px, up)


@dataclasses.dataclass(frozen=True)
class ClipDiagnostics:
    """What the analysis computed on the way, for figures: the whole-frame flow summary, the
    subject view (None if no subject), and the leg cells [T, rows, cols, 2] sampled at `fps`
    from time t0 (None if the legs were not read)."""

    summary: flowlib.FlowSummary
    view: "SubjectView | None"
    leg_cells: np.ndarray | None
    fps: float
    t0: float = 0.0


def _downscale(gray: np.ndarray, side: int) -> tuple[np.ndarray, float]:
    h, w = gray.shape[1:3]
    s = min(1.0, side / max(w, h))
    if s >= 1.0:
        return gray, 1.0
    size = (max(8, int(round(w * s))), max(8, int(round(h * s))))
    return np.stack([cv2.resize(g, size, interpolation=cv2.INTER_AREA) for g in gray]), size[0] / w


def _longest_run(ok: np.ndarray) -> tuple[int, int]:
    best, start = (0, 0), None
    for i, v in enumerate(list(ok) + [False]):
        if v and start is None:
            start = i
        elif not v and start is not None:
            if i - start > best[1] - best[0]:
                best = (start, i)
            start = None
    return best


def find_subject(
    small_gray: np.ndarray,
    summary: flowlib.FlowSummary,
    track: SubjectTrack,
    to_work: float,
    work_w: int,
    pair_times: np.ndarray,
) -> SubjectView:
    """The subject's boxes (see SubjectView): silhouettes when the camera stands still and the
    subject moves on (a background model needs it elsewhere in most frames); with a moving camera,
    silhouettes on a stabilized canvas, else the moving corners' boxes; else flow blobs."""
    cell = small_gray.shape[2] / summary.small_flows.shape[2]
    flow_boxes = track.boxes * cell
    source, boxes = "flow", flow_boxes
    static = float(np.mean(summary.camera_moving)) < subject.STATIC_SHARE
    if static and np.isfinite(track.width):
        centre = 0.5 * (flow_boxes[:, 0] + flow_boxes[:, 2])
        if np.nanstd(centre) > 0.3 * track.width * cell:
            sil, _ = subject.silhouette_boxes(small_gray, flow_boxes)
            if sil is not None:
                source, boxes = "silhouette", 0.5 * (sil[1:] + sil[:-1])
    elif np.isfinite(track.width) and summary.camera_transforms is not None:
        # A moving camera: the same background model on frames stabilized onto one canvas.
        sil, found = subject.stabilized_boxes(small_gray, summary.camera_transforms, flow_boxes)
        if sil is not None and found >= STABILIZED_FOUND:
            source, boxes = "stabilized silhouette", 0.5 * (sil[1:] + sil[:-1])
        elif summary.corner_boxes is not None:
            # A camera that follows the subject: the flow blobs miss its plain trunk (see
            # flow.moving_corners_box); the corners that do not move with the background hold it.
            pts, found = subject.one_size_boxes(summary.corner_boxes)
            if pts is not None and found >= STABILIZED_FOUND:
                source, boxes = "moving corners", pts
    boxes = boxes / to_work
    width = boxes[:, 2] - boxes[:, 0]
    inside = (np.minimum(boxes[:, 2], work_w) - np.maximum(boxes[:, 0], 0)) >= INSIDE_SHARE * width
    a, b = _longest_run(inside & np.isfinite(boxes[:, 0]))
    if b - a > 1:  # the middle LEG_SECONDS of the run: away from a start-up or a stop
        times = np.asarray(pair_times)
        while b - a > 8 and times[b - 1] - times[a] > LEG_SECONDS:
            a, b = a + 1, b - 1
    return SubjectView(
        boxes=boxes,
        source=source,
        frames=(a, b + 1 if b > a else a),
        camera_moving=float(np.mean(summary.camera_moving)),
    )


def _legs_and_evidence(
    clip: vio.VideoClip, gray: np.ndarray, view: SubjectView, sig: BodySignals, body_px: float
):
    """(LegEvidence, the two halves' class probabilities, leg cells sampled uniformly, their start
    time) where the subject is in view."""
    a, b = view.frames
    legs = limbs.leg_motion(gray[a:b], view.boxes[a : b - 1])
    pair_t = 0.5 * (clip.times[a + 1 : b] + clip.times[a : b - 1])
    shape = legs.cells.shape[1:]
    t, sampled = vio.resample_uniform(pair_t, legs.cells.reshape(len(pair_t), -1), clip.fps)
    body = None
    if sig is not None:
        vert = np.interp(t, sig.t, sig.vertical)
        pitch = np.interp(t, sig.t, sig.pitch)
        body = (vert, pitch)
    # The body's own rise and pitch show against a still background. A camera that moves leaves
    # what its compensation misses in them (random-view renders: trots "rose" 0.2-0.7 body lengths
    # under pans and tracking shots), and one that follows the subject hides them.
    body_seen = view.source == "silhouette"  # a still camera's background model
    cells = sampled.reshape(len(t), *shape)
    vert, pitch = body if body else (None, None)
    # On a plain floor nothing was compensated: a camera that follows the subject hides its rise,
    # not its pitch.
    narrowed = view.source == NARROWED
    feet = _feet(view, legs.forward, pair_t, clip.fps) if narrowed else None
    ev = gait_read.leg_evidence(
        cells, clip.fps, vert, pitch, body_px, body_seen=body_seen, feet=feet, pitch_seen=narrowed
    )
    probs, strides = gait_read.classify(ev)
    best = max(probs, key=probs.get) if probs else None
    halves = gait_read.halves_readings(
        cells,
        clip.fps,
        vert,
        pitch,
        body_px,
        body_seen,
        strides.get(best, float("nan")) if best else float("nan"),
        feet,
        narrowed,
    )
    return ev, halves, cells, float(t[0])


def _feet(view: SubjectView, forward: int, pair_t: np.ndarray, fps: float) -> np.ndarray | None:
    """[T, 2] front and rear feet heights on a plain floor (SubjectView.feet), sampled like the
    leg cells; None where the mask shows them in under FEET_FOUND of the pairs."""
    if view.feet is None or np.isfinite(view.feet[:, 0]).mean() < FEET_FOUND:
        return None
    right, left = _fill_gaps(view.feet[:, 0]), _fill_gaps(view.feet[:, 1])
    front_rear = np.stack([right, left] if forward > 0 else [left, right], 1)
    return vio.resample_uniform(pair_t, front_rear, fps)[1]


def estimate(ev: "gait_read.LegEvidence", gait_hint: str | None):
    """(gait, confidence, probabilities, stride_hz, stride_confidence)."""
    probs, strides = gait_read.classify(ev)
    if not probs or ev.periodic < gait_read.PERIODIC_MIN:
        gait, conf = "unknown", 1.0 - ev.periodic
        stride = ev.dominant_hz if np.isfinite(ev.dominant_hz) else float("nan")
        best = max(probs, key=probs.get) if probs else None
        stride = strides.get(best, stride) if best else stride
    else:
        gait = max(probs, key=probs.get)
        conf, stride = probs[gait], strides[gait]
    if gait_hint is not None:
        stride = strides.get(gait_hint, stride) if strides else stride
        gait, conf = gait_hint, 1.0
    return (
        gait,
        float(conf),
        {k: round(float(v), 4) for k, v in probs.items()},
        float(stride),
        float(ev.periodic),
    )


def go2_speed(gait: str, speed_bl: float) -> tuple[float, bool]:
    """(commanded m/s, clamped?): the clip's body lengths per second on the Go2's body, within
    what the Go2 does in that gait (GO2_GAIT_SPEED)."""
    lo, hi = GO2_GAIT_SPEED.get(gait, (0.1, 1.0))
    raw = speed_bl * GO2_BODY_LENGTH_M
    return round(float(np.clip(raw, lo, hi)), 3), not lo <= raw <= hi


def read_clip(path: str | os.PathLike, **kwargs) -> vio.VideoClip:
    """vio.read_video at the analysis's working size (learn and analyze read the same frames)."""
    kwargs.setdefault("max_side", ANALYSIS_MAX_SIDE)
    return vio.read_video(path, **kwargs)


def analyze_clip(
    clip: vio.VideoClip, k: int = 16, gait_hint: str | None = None, config: AnalysisConfig = AnalysisConfig()
):
    """Analyse a decoded clip. Returns (VideoAnalysis, ClipDiagnostics) — the latter feeds figures.

    Raises ClipTooShortError when the subject is in the picture for fewer than
    vio.MIN_STRIDES strides at the stride found."""
    if gait_hint is not None:
        gait_hint = canonical_gait(gait_hint)
    gray = clip.gray()
    small, to_work = _downscale(gray, config.flow_side)
    summary = flowlib.summarize_flow(
        small, clip.frame_intervals(), config.flow, config.camera, config.small_side
    )
    frame_scores = sel.frame_scores_from_pairs(summary.pair_scores)
    k_eff = min(k, clip.n_frames)
    track = track_subject(summary.small_flows)
    features = motion_pattern_features(summary.small_flows, track) if np.isfinite(track.width) else None
    motion = sel.select_motion_frames(frame_scores, k_eff, config.selection, features)
    uniform = sel.uniform_indices(clip.n_frames, k_eff)
    notes = []
    if clip.n_repeats:
        notes.append(f"{clip.n_repeats} repeated frames dropped (the file repeats pictures; times kept)")
    reading = _read_gait(clip, gray, small, summary, track, to_work, gait_hint, notes, config.plain_floor)
    travels = summary.camera_travels()
    if travels:
        notes.append(
            f"the camera travels with the subject: one 2-D motion explains "
            f"{summary.moving_camera_fit():.0%} of the background "
            f"(parallax), so the body's own rise and pitch are uncertain and no gait reading is taken as "
            f"clear without --gait"
        )
    spec, analysis_fields = _gait_fields(clip, reading, gait_hint, notes)
    view = reading.view
    analysis = VideoAnalysis(
        path=clip.path,
        gait_spec=spec,
        gait_from_hint=gait_hint is not None,
        frames_motion=tuple(int(i) for i in motion.indices),
        frames_uniform=tuple(int(i) for i in uniform),
        motion_scores=tuple(float(s) for s in frame_scores),
        selection_reasons=tuple(motion.reasons),
        n_frames=clip.n_frames,
        fps=clip.fps,
        n_corrupt=clip.n_corrupt,
        duration_s=clip.duration,
        camera_moving_fraction=float(np.mean(summary.camera_moving)),
        frame_size=clip.size,
        subject=view.source if view else "none",
        subject_frames=view.frames if view else (0, 0),
        n_repeats=clip.n_repeats,
        notes=tuple(notes),
        camera_travels=travels,
        **analysis_fields,
    )
    return analysis, ClipDiagnostics(
        summary=summary, view=view, leg_cells=reading.cells, fps=clip.fps, t0=reading.t0
    )


@dataclasses.dataclass(frozen=True)
class _GaitReading:
    """What the legs and the body said, where a subject was found (fields None where not)."""

    view: "SubjectView | None" = None
    estimate: tuple | None = None  # (gait, confidence, probabilities, stride_hz, stride_confidence)
    evidence: "gait_read.LegEvidence | None" = None
    body: BodySignals | None = None
    body_len_cells: float | None = None
    cell: float = 1.0  # working px per small-grid cell
    cells: np.ndarray | None = None
    t0: float = 0.0


def _without_reflection(
    gray: np.ndarray, view: SubjectView, summary: flowlib.FlowSummary, to_work: float, notes: list
) -> SubjectView:
    """The view with its boxes cut at the ground line where the floor mirrors the subject. Under
    a moving camera the test reads the flow with the camera's motion taken out."""
    a, b = view.frames
    camera = None
    if view.camera_moving >= subject.STATIC_SHARE and summary.camera_transforms is not None:
        camera = np.array(summary.camera_transforms[a : b - 1], np.float64)
        camera[:, :, 2] /= to_work  # the flow's pixels to the frames'
    share, score = reflection.mirror_line(gray[a:b], view.boxes[a : b - 1], camera)
    if share is None or share >= reflection.KEEP_SHARE:  # the box already ends at the feet
        return view
    notes.append(
        f"the floor mirrors the subject below its feet (a reflection, mirror score {score:.2f}); "
        f"the subject box was cut at {share:.2f} of its height"
    )
    return dataclasses.replace(view, boxes=reflection.cut_boxes(view.boxes, share), reflection_cut=share)


NARROWED = "flow, narrowed on a plain floor"


def _on_plain_floor(clip: vio.VideoClip, view: SubjectView) -> SubjectView:
    """The flow's boxes narrowed to what is neither floor nor shadow, and the feet's heights
    (video.shadow), where the floor is plain; the view as it is elsewhere. Only the frames the
    legs are read in, at the flow's resolution (a mask needs no more)."""
    a, b = view.frames
    s = min(1.0, FLOW_SIDE / max(clip.size))
    frames = clip.frames[a:b]
    if s < 1.0:
        size = (max(8, round(clip.size[0] * s)), max(8, round(clip.size[1] * s)))
        frames = np.stack([cv2.resize(f, size, interpolation=cv2.INTER_AREA) for f in frames])
    found = shadowlib.on_plain_floor(frames, view.boxes[a : b - 1] * s)
    if found is None:
        return view
    narrowed, feet = found
    boxes = view.boxes.copy()
    boxes[a : b - 1] = narrowed / s
    return dataclasses.replace(view, boxes=boxes, source=NARROWED, feet=feet / s)


def _read_gait(
    clip, gray, small, summary, track, to_work, gait_hint, notes: list, plain_floor: bool = True
) -> _GaitReading:
    """Find the subject, measure its legs and body and read the gait (notes: what the reader
    should know, appended)."""
    cell = clip.size[0] / summary.small_flows.shape[2]
    if not np.isfinite(track.width):
        return _GaitReading(cell=cell)
    pair_times = 0.5 * (clip.times[1:] + clip.times[:-1])
    view = find_subject(small, summary, track, to_work, clip.size[0], pair_times)
    if view.frames[1] - view.frames[0] < vio.MIN_FRAMES:
        notes.append("the subject is never wholly in the picture for long enough to read its legs")
        return _GaitReading(view=view, cell=cell)
    if view.frames != (0, clip.n_frames):
        notes.append(
            f"gait read from frames {view.frames[0]}-{view.frames[1] - 1}, where the subject is "
            f"inside the picture"
        )
    view = _without_reflection(gray, view, summary, to_work, notes)
    if view.source == "flow" and plain_floor:
        view = _on_plain_floor(clip, view)
    # The body's motion inside the box that holds it: the flow blob misses a following camera's
    # subject, and takes a floor reflection in.
    if view.source in ("moving corners", NARROWED) or view.reflection_cut is not None:
        box_cells = view.boxes / cell
        a, b = view.frames if view.source == NARROWED else (0, len(box_cells) + 1)  # only those narrowed
        size = np.nanmedian(box_cells[a : b - 1, 2:] - box_cells[a : b - 1, :2], axis=0)
        track = dataclasses.replace(track, boxes=box_cells, width=float(size[0]), height=float(size[1]))
    sig = body_signals(summary, track, pair_times, clip.fps)
    body_len_cells = body_length_cells(
        summary.small_flows, track, sig.direction, float(np.median(sig.forward))
    )
    body_px = (body_len_cells or 0.6 * track.width) * cell
    ev, halves, cells, t0 = _legs_and_evidence(clip, gray, view, sig, body_px)
    est = estimate(ev, gait_hint)
    if gait_hint is None and est[0] in GAIT_OFFSETS:
        conf, capped = gait_read.steady_confidence(est[0], est[1], halves)
        if capped:
            seen = " and ".join(max(h, key=h.get) for h in halves if h)
            notes.append(
                f"the clip's halves read {seen} on their own, not {est[0]}: the reading changes "
                f"over the clip (something crossing the view, a camera bump?); confidence "
                f"{est[1]:.2f} -> {conf:.2f}"
            )
            est = (est[0], conf, *est[2:])
    return _GaitReading(
        view=view,
        estimate=est,
        evidence=ev,
        body=sig,
        body_len_cells=body_len_cells,
        cell=cell,
        cells=cells,
        t0=t0,
    )


def _gait_fields(
    clip: vio.VideoClip, r: _GaitReading, gait_hint: str | None, notes: list
) -> tuple[GaitSpec, dict]:
    """(the GaitSpec to train, VideoAnalysis's gait fields) from a reading; the spec of the hint
    (or a trot) with nothing measured where there is no reading."""
    if r.estimate is None:
        gait = gait_hint or "unknown"
        spec = GaitSpec.for_gait(gait_hint or "trot")
        return spec, dict(
            gait=gait,
            gait_confidence=1.0 if gait_hint else 0.0,
            gait_probabilities={},
            stride_hz=spec.stride_hz,
            stride_confidence=0.0,
            speed_body_lengths_per_s=None,
            direction="unknown",
            evidence={},
        )
    gait, conf, probs, stride, stride_conf = r.estimate
    a, b = r.view.frames
    seen_s = float(clip.times[b - 1] - clip.times[a]) + 1.0 / clip.fps
    if np.isfinite(stride) and gait != "unknown" and seen_s * stride < vio.MIN_STRIDES:
        raise vio.ClipTooShortError(
            clip.path,
            f"too short: the subject is in the picture for {seen_s:.2f} s, {seen_s * stride:.1f} "
            f"strides at the {stride:.2f} Hz found, and reading a gait needs {vio.MIN_STRIDES:g}. "
            f"Use a longer clip in which the whole animal or robot stays in view",
        )
    spec_name = gait if gait in GAIT_OFFSETS else (max(probs, key=probs.get) if probs else "trot")
    stride = float(
        np.clip(stride if np.isfinite(stride) else GaitSpec.for_gait(spec_name).stride_hz, 0.1, 10.0)
    )
    speed_bl = None
    overrides = {"stride_hz": stride}
    if r.body_len_cells is not None:
        speed_bl = abs(float(np.median(r.body.forward))) * clip.fps / (r.body_len_cells * r.cell)
        overrides["forward_speed"], clamped = go2_speed(spec_name, speed_bl)
        if clamped:
            notes.append(
                f"speed {speed_bl:.2f} body lengths/s is {speed_bl * GO2_BODY_LENGTH_M:.2f} m/s on the "
                f"Go2, clamped to {overrides['forward_speed']} m/s for a {spec_name}"
            )
    direction = {1: "left_to_right", -1: "right_to_left", 0: "unknown"}[r.body.direction]
    return GaitSpec.for_gait(spec_name, **overrides), dict(
        gait=gait,
        gait_confidence=conf,
        gait_probabilities=probs,
        stride_hz=stride,
        stride_confidence=stride_conf,
        speed_body_lengths_per_s=speed_bl,
        direction=direction,
        evidence=r.evidence.to_dict(),
    )


def body_length_cells(
    small_flows: np.ndarray, track: SubjectTrack, direction: int, body_speed: float
) -> float | None:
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


def analyze_video(
    path: str | os.PathLike,
    k: int = 16,
    gait_hint: str | None = None,
    start: float | None = None,
    end: float | None = None,
    crop: tuple[int, int, int, int] | None = None,
    config: AnalysisConfig = AnalysisConfig(),
    max_side: int = ANALYSIS_MAX_SIDE,
    fps: float | None = None,
) -> VideoAnalysis:
    """Read, select frames and estimate the gait of one clip (see VideoAnalysis)."""
    clip = read_clip(path, start=start, end=end, crop=crop, max_side=max_side, fps=fps)
    return analyze_clip(clip, k=k, gait_hint=gait_hint, config=config)[0]
