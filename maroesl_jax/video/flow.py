"""Dense optical flow (Farneback), camera-motion compensation and the motion score.

The motion score of the pair (k, k+1) is the paper's sigma_k: the mean over pixels of the L2
norm of the flow vector. On a panning camera the whole background moves and would dominate
sigma_k, so the dominant global motion (median flow, or a robust affine fit) is subtracted
first. The subtraction is gated: when the global motion is below `min_shift_px` (a static
camera, where the median is sensor noise), nothing is subtracted and sigma_k is bit-for-bit
the uncompensated score.
"""

from __future__ import annotations

import dataclasses
from typing import Iterator

import cv2
import numpy as np


@dataclasses.dataclass(frozen=True)
class FarnebackParams:
    """cv2.calcOpticalFlowFarneback settings chosen for animal/robot clips at ~320 px wide.

    levels=4 with pyr_scale=0.5: a swinging foot moves 10-25 px per frame at 30 fps; four
      pyramid levels (down to 1/8) keep those displacements within the coarse level's reach.
    winsize=13: averaging window. Smaller windows follow thin limbs but get noisy on fur and
      low-texture bodies; larger ones smear a leg's motion into the background.
    iterations=3, poly_n=5, poly_sigma=1.1: OpenCV's recommended pair for poly_n=5; more
      iterations barely change the score and cost time.
    gaussian=False: a box window; the Gaussian one costs about the same here and changes the
      mean-norm score by a few per cent, so the plain default stays.
    """

    pyr_scale: float = 0.5
    levels: int = 4
    winsize: int = 13
    iterations: int = 3
    poly_n: int = 5
    poly_sigma: float = 1.1
    gaussian: bool = False

    def flags(self) -> int:
        return cv2.OPTFLOW_FARNEBACK_GAUSSIAN if self.gaussian else 0


@dataclasses.dataclass(frozen=True)
class CameraMotionConfig:
    """How the camera's own motion is removed before scoring.

    method: "median" (one translation: pans, tracking shots), "affine" (pans plus zoom and
    slight rotation, least squares with outlier rejection), or "none".
    min_shift_px: global motion below this many pixels per frame counts as a static camera.
    """

    method: str = "median"
    min_shift_px: float = 0.35

    def __post_init__(self):
        if self.method not in ("median", "affine", "none"):
            raise ValueError(f"camera motion method must be 'median', 'affine' or 'none', got {self.method!r}")


def dense_flow(prev_gray: np.ndarray, gray: np.ndarray, params: FarnebackParams = FarnebackParams()) -> np.ndarray:
    """[H, W, 2] float32 flow (dx, dy) in pixels from prev_gray to gray."""
    return cv2.calcOpticalFlowFarneback(prev_gray, gray, None, params.pyr_scale, params.levels,
                                        params.winsize, params.iterations, params.poly_n,
                                        params.poly_sigma, params.flags())


def iter_flows(gray_frames, params: FarnebackParams = FarnebackParams()) -> Iterator[np.ndarray]:
    """Flow of each consecutive pair, one at a time (a clip's flows do not fit memory at 480p)."""
    prev = None
    for g in gray_frames:
        if prev is not None:
            yield dense_flow(prev, g, params)
        prev = g


def motion_score(flow: np.ndarray) -> float:
    """sigma_k: mean over pixels of the flow vector's L2 norm."""
    return float(np.mean(np.sqrt(flow[..., 0] ** 2 + flow[..., 1] ** 2)))


def _affine_field(flow: np.ndarray, step: int = 4, rounds: int = 3) -> np.ndarray:
    """Robust least-squares affine flow model u = A [x, y, 1], evaluated on the full grid."""
    h, w = flow.shape[:2]
    ys, xs = np.mgrid[0:h:step, 0:w:step]
    sub = flow[0:h:step, 0:w:step].reshape(-1, 2).astype(np.float64)
    design = np.stack([xs.ravel() / w - 0.5, ys.ravel() / h - 0.5, np.ones(xs.size)], axis=1)
    keep = np.ones(len(sub), bool)
    coef = np.zeros((3, 2))
    for _ in range(rounds):
        coef, *_ = np.linalg.lstsq(design[keep], sub[keep], rcond=None)
        resid = np.linalg.norm(sub - design @ coef, axis=1)
        scale = 1.4826 * np.median(resid[keep]) + 1e-3
        keep = resid < 2.5 * scale
        if keep.sum() < 12:
            break
    yy, xx = np.mgrid[0:h, 0:w]
    grid = np.stack([xx / w - 0.5, yy / h - 0.5, np.ones_like(xx, dtype=np.float64)], axis=-1)
    return (grid @ coef).astype(np.float32)


def camera_motion(flow: np.ndarray, cfg: CameraMotionConfig = CameraMotionConfig()):
    """The dominant (camera) motion of one flow field.

    Returns (field, shift): field is None for a static camera (nothing to subtract), else an
    [H, W, 2] (affine) or [2] (median) array to subtract; shift is the median translation in
    px/frame, reported either way.
    """
    shift = np.median(flow.reshape(-1, 2), axis=0).astype(np.float32)
    if cfg.method == "none":
        return None, shift
    if cfg.method == "median":
        return (shift if float(np.hypot(*shift)) >= cfg.min_shift_px else None), shift
    field = _affine_field(flow)
    magnitude = np.sqrt((field ** 2).sum(-1))
    return (field if float(np.median(magnitude)) >= cfg.min_shift_px else None), shift


def compensate(flow: np.ndarray, cfg: CameraMotionConfig = CameraMotionConfig()):
    """(compensated flow, shift, camera_moving). Returns `flow` itself on a static camera."""
    field, shift = camera_motion(flow, cfg)
    if field is None:
        return flow, shift, False
    return flow - field, shift, True


@dataclasses.dataclass(frozen=True)
class FlowSummary:
    """What later stages need from a clip's flows, without keeping full-size fields.

    pair_scores: [T-1] sigma_k after camera compensation (the selection score).
    raw_scores: [T-1] sigma_k of the raw flow. camera_shift: [T-1, 2] median flow, px/frame.
    camera_moving: [T-1] whether compensation was applied. small_flows: [T-1, h, w, 2]
    compensated flow averaged onto a coarse grid (area average, in working-size pixels).
    flow_size: (W, H) of the full flow fields. All flows are per nominal frame interval.
    """

    pair_scores: np.ndarray
    raw_scores: np.ndarray
    camera_shift: np.ndarray
    camera_moving: np.ndarray
    small_flows: np.ndarray
    flow_size: tuple[int, int]


def small_grid_size(width: int, height: int, small_side: int) -> tuple[int, int]:
    s = min(1.0, small_side / max(width, height))
    return max(4, int(round(width * s))), max(4, int(round(height * s)))


def summarize_flow(gray_frames: np.ndarray, intervals: np.ndarray | None = None,
                   params: FarnebackParams = FarnebackParams(),
                   camera: CameraMotionConfig = CameraMotionConfig(), small_side: int = 128) -> FlowSummary:
    """Flow of every consecutive pair of `gray_frames` [T, H, W], reduced to a FlowSummary.

    intervals: [T-1] seconds between frames; flows are rescaled to the median interval, so a
    variable-frame-rate clip (or one with skipped corrupt frames) scores motion, not gaps.
    """
    gray_frames = np.asarray(gray_frames)
    n = len(gray_frames)
    if n < 2:
        raise ValueError(f"need at least 2 frames for optical flow, got {n}")
    h, w = gray_frames.shape[1:3]
    sw, sh = small_grid_size(w, h, small_side)
    ratio = np.ones(n - 1)
    if intervals is not None:
        intervals = np.asarray(intervals, dtype=np.float64)
        ratio = intervals / np.median(intervals)
    pair, raw, shift, moving = (np.zeros(n - 1), np.zeros(n - 1), np.zeros((n - 1, 2), np.float32),
                                np.zeros(n - 1, bool))
    small = np.zeros((n - 1, sh, sw, 2), np.float32)
    for k, flow in enumerate(iter_flows(gray_frames, params)):
        if ratio[k] != 1.0:
            flow = flow / np.float32(ratio[k])
        raw[k] = motion_score(flow)
        comp, shift[k], moving[k] = compensate(flow, camera)
        pair[k] = raw[k] if not moving[k] else motion_score(comp)
        small[k] = cv2.resize(comp, (sw, sh), interpolation=cv2.INTER_AREA)
    return FlowSummary(pair_scores=pair, raw_scores=raw, camera_shift=shift, camera_moving=moving,
                       small_flows=small, flow_size=(w, h))
