"""Dense optical flow (Farneback), camera-motion compensation and the motion score.

The motion score of the pair (k, k+1) is the paper's sigma_k: the mean over pixels of the L2
norm of the flow vector. On a panning camera the whole background moves and would dominate
sigma_k, so the dominant global motion is subtracted first: by default OpenCV's RANSAC fit of a
similarity transform (pan, zoom, roll) to the flow at tracked points, in which the moving
subject is the outlier set. The subtraction is gated: when the global motion is below
`min_shift_px` (a static camera, where the fit is sensor noise), nothing is subtracted and
sigma_k is bit-for-bit the uncompensated score.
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

    method: "similarity" (pan, zoom and roll: OpenCV's RANSAC fit of a 4-parameter transform to
    tracked background points), "affine" (the same with a full 6-parameter affine), "median"
    (one translation, the median flow), or "none".
    min_shift_px: camera motion below this many pixels per frame counts as a static camera.
    """

    method: str = "similarity"
    min_shift_px: float = 0.35

    def __post_init__(self):
        if self.method not in ("similarity", "affine", "median", "none"):
            raise ValueError(
                f"camera motion method must be 'similarity', 'affine', 'median' or 'none', "
                f"got {self.method!r}"
            )


def dense_flow(
    prev_gray: np.ndarray, gray: np.ndarray, params: FarnebackParams = FarnebackParams()
) -> np.ndarray:
    """[H, W, 2] float32 flow (dx, dy) in pixels from prev_gray to gray."""
    return cv2.calcOpticalFlowFarneback(
        prev_gray,
        gray,
        None,
        params.pyr_scale,
        params.levels,
        params.winsize,
        params.iterations,
        params.poly_n,
        params.poly_sigma,
        params.flags(),
    )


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


def _track_points(gray: np.ndarray, max_points: int = 400) -> np.ndarray:
    """[N, 2] float32 corners worth tracking (Shi-Tomasi), plus a coarse grid where texture is thin."""
    h, w = gray.shape
    pts = cv2.goodFeaturesToTrack(gray, max_points, 0.01, max(3, min(h, w) // 40))
    ys, xs = np.mgrid[h // 16 : h : h // 8, w // 16 : w : w // 8]
    grid = np.stack([xs.ravel(), ys.ravel()], 1).astype(np.float32)
    return grid if pts is None else np.concatenate([pts.reshape(-1, 2), grid])


def _flow_at_points(flow: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """[N, 2] flow at the pixels nearest the [N, 2] points (clipped to the frame)."""
    h, w = flow.shape[:2]
    xi = np.clip(pts[:, 0].round().astype(int), 0, w - 1)
    yi = np.clip(pts[:, 1].round().astype(int), 0, h - 1)
    return flow[yi, xi]


def fit_camera_motion(
    flow: np.ndarray, gray: np.ndarray | None, method: str = "similarity", rows: tuple[int, int] | None = None
):
    """(2x3 transform, inlier share) of the dominant motion in `flow`, by RANSAC.

    The flow is read at tracked points of `gray` (the first frame of the pair), only those in
    `rows` (y0, y1) if given; the moving subject is the outlier set. None where no fit is found.
    """
    h, w = flow.shape[:2]
    pts = _track_points(gray) if gray is not None else _track_points(np.zeros((h, w), np.uint8))
    if rows is not None:
        pts = pts[(pts[:, 1] >= rows[0]) & (pts[:, 1] < rows[1])]
        if len(pts) < 6:
            return None, 0.0
    dst = pts + _flow_at_points(flow, pts)
    estimate = cv2.estimateAffinePartial2D if method == "similarity" else cv2.estimateAffine2D
    m, inliers = estimate(pts, dst, method=cv2.RANSAC, ransacReprojThreshold=1.0, maxIters=500)
    if m is None:
        return None, 0.0
    return m, float(inliers.mean())


def motion_field(m: np.ndarray, w: int, h: int) -> np.ndarray:
    """[H, W, 2] displacement of every pixel under the 2x3 transform m."""
    yy, xx = np.mgrid[0:h, 0:w].astype(np.float32)
    fx = m[0, 0] * xx + m[0, 1] * yy + m[0, 2] - xx
    fy = m[1, 0] * xx + m[1, 1] * yy + m[1, 2] - yy
    return np.stack([fx, fy], -1).astype(np.float32)


IDENTITY = np.float32([[1, 0, 0], [0, 1, 0]])


def camera_motion(
    flow: np.ndarray, cfg: CameraMotionConfig = CameraMotionConfig(), gray: np.ndarray | None = None
):
    """The dominant (camera) motion of one flow field.

    Returns (field, shift, transform, fit): field is None for a static camera (nothing to
    subtract), else an [H, W, 2] (similarity, affine) or [2] (median) array to subtract; shift is
    the camera's translation at the frame centre in px/frame (the median flow for "median" and
    "none"); transform is the 2x3 map from this frame's pixels to the next one's (IDENTITY for a
    still camera, NaN where the fit failed); fit is the share of tracked points that the fitted
    transform explains within 1 px (NaN where nothing was fitted): a camera that travels past
    things at several depths (parallax) is no single 2-D motion and explains fewer.
    """
    shift = np.median(flow.reshape(-1, 2), axis=0).astype(np.float32)
    if cfg.method == "none":
        return None, shift, IDENTITY, float("nan")
    if cfg.method == "median":
        if float(np.hypot(*shift)) < cfg.min_shift_px:
            return None, shift, IDENTITY, float("nan")
        return shift, shift, np.float32([[1, 0, shift[0]], [0, 1, shift[1]]]), float("nan")
    m, fit = fit_camera_motion(flow, gray, cfg.method)
    if m is None:  # unknown: NaN, so that a chain of these maps (video.stabilize) is refused
        return None, shift, np.full((2, 3), np.nan, np.float32), float("nan")
    h, w = flow.shape[:2]
    field = motion_field(m, w, h)
    centre = field[h // 2, w // 2]
    # Below min_shift_px the fit is mostly noise; chained (video.stabilize) its sum drifts more
    # than a slow sway would (measured: a hand-held trot read 0.55 instead of 0.63), so it is 0.
    if float(np.median(np.sqrt((field**2).sum(-1)))) < cfg.min_shift_px:
        return None, centre.astype(np.float32), IDENTITY, float("nan")
    return field, centre.astype(np.float32), np.asarray(m, np.float32), fit


MOVING_CORNER_PX = 1.0  # a corner moves with the subject when the camera's motion misses it by this


def moving_corners_box(comp: np.ndarray, gray: np.ndarray, cluster_px: int = 4) -> np.ndarray:
    """(x0, y0, x1, y1) of the largest cluster of corners (Shi-Tomasi) whose compensated flow
    `comp` exceeds MOVING_CORNER_PX, in `comp`'s pixels; NaN where fewer than 4 move.

    The flow blobs of a camera that follows the subject miss a plain trunk: dense flow fills a
    patch without texture from its surroundings, and there the surroundings are the background.
    A corner (a joint, the trunk's ends, the head) holds its own motion. Corners within about
    five `cluster_px` cells of each other form one cluster. A planted foot moves with the
    ground, so the box's bottom may stop a little above it (the leg band reaches below the box)."""
    h, w = comp.shape[:2]
    pts = cv2.goodFeaturesToTrack(gray, 600, 0.01, max(3, min(h, w) // 60))
    if pts is None:
        return np.full(4, np.nan)
    pts = pts.reshape(-1, 2)
    moving = pts[np.hypot(*_flow_at_points(comp, pts).T) > MOVING_CORNER_PX]
    if len(moving) < 4:
        return np.full(4, np.nan)
    cells = (moving // cluster_px).astype(int)
    occupied = np.zeros((h // cluster_px + 1, w // cluster_px + 1), np.uint8)
    occupied[cells[:, 1], cells[:, 0]] = 1
    _, labels = cv2.connectedComponents(cv2.dilate(occupied, np.ones((5, 5), np.uint8)))
    label = labels[cells[:, 1], cells[:, 0]]
    cluster = moving[label == np.bincount(label).argmax()]
    if len(cluster) < 4:
        return np.full(4, np.nan)
    return np.array([cluster[:, 0].min(), cluster[:, 1].min(), cluster[:, 0].max(), cluster[:, 1].max()])


def compensate(
    flow: np.ndarray, cfg: CameraMotionConfig = CameraMotionConfig(), gray: np.ndarray | None = None
):
    """(compensated flow, shift, camera_moving, transform, fit) (see camera_motion). Returns
    `flow` itself on a static camera."""
    field, shift, transform, fit = camera_motion(flow, cfg, gray)
    if field is None:
        return flow, shift, False, transform, fit
    return flow - field, shift, True, transform, fit


@dataclasses.dataclass(frozen=True)
class FlowSummary:
    """What later stages need from a clip's flows, without keeping full-size fields.

    pair_scores: [T-1] sigma_k after camera compensation (the selection score).
    raw_scores: [T-1] sigma_k of the raw flow. camera_shift: [T-1, 2] median flow, px/frame.
    camera_moving: [T-1] whether compensation was applied. small_flows: [T-1, h, w, 2]
    compensated flow averaged onto a coarse grid (area average, in working-size pixels).
    camera_transforms: [T-1, 2, 3] the camera's map from frame k's pixels to frame k+1's
    (identity where the camera stood still), at the size of the flow fields.
    camera_shift is the camera's translation at the frame centre. camera_fit: [T-1] share of
    tracked points the camera's transform explains (NaN where the camera stood still).
    corner_boxes: [T-1, 4] the moving corners' box per pair (moving_corners_box; NaN where none),
    in the flow fields' pixels.
    flow_size: (W, H) of the full flow fields. All flows are per nominal frame interval.
    """

    pair_scores: np.ndarray
    raw_scores: np.ndarray
    camera_shift: np.ndarray
    camera_moving: np.ndarray
    small_flows: np.ndarray
    flow_size: tuple[int, int]
    camera_transforms: np.ndarray | None = None
    camera_fit: np.ndarray | None = None
    corner_boxes: np.ndarray | None = None

    def moving_camera_fit(self) -> float:
        """Median camera_fit over the pairs where the camera moved (NaN where none was fitted)."""
        if self.camera_fit is None:
            return float("nan")
        fits = self.camera_fit[self.camera_moving]
        return float(np.nanmedian(fits)) if np.isfinite(fits).any() else float("nan")

    def camera_travels(self, moving_share: float = 0.5, min_fit: float = 0.75) -> bool:
        """Whether the camera moves in most pairs and one 2-D motion explains less than
        `min_fit` of the background there: a dolly or tracking shot past things at several
        depths, whose parallax no compensation removes (a pan or a zoom is one 2-D motion)."""
        if float(np.mean(self.camera_moving)) < moving_share:
            return False
        return bool(self.moving_camera_fit() < min_fit)  # NaN (nothing fitted) compares False


def small_grid_size(width: int, height: int, small_side: int) -> tuple[int, int]:
    s = min(1.0, small_side / max(width, height))
    return max(4, int(round(width * s))), max(4, int(round(height * s)))


def summarize_flow(
    gray_frames: np.ndarray,
    intervals: np.ndarray | None = None,
    params: FarnebackParams = FarnebackParams(),
    camera: CameraMotionConfig = CameraMotionConfig(),
    small_side: int = 128,
) -> FlowSummary:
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
    pair, raw, shift, moving = (
        np.zeros(n - 1),
        np.zeros(n - 1),
        np.zeros((n - 1, 2), np.float32),
        np.zeros(n - 1, bool),
    )
    small = np.zeros((n - 1, sh, sw, 2), np.float32)
    transforms = np.zeros((n - 1, 2, 3), np.float32)
    fits = np.full(n - 1, np.nan)
    corners = np.full((n - 1, 4), np.nan)
    for k, flow in enumerate(iter_flows(gray_frames, params)):
        if ratio[k] != 1.0:
            flow = flow / np.float32(ratio[k])
        raw[k] = motion_score(flow)
        comp, shift[k], moving[k], fitted, fits[k] = compensate(flow, camera, gray_frames[k])
        transforms[k] = IDENTITY + np.float32(ratio[k]) * (fitted - IDENTITY)  # the gap's own motion
        pair[k] = raw[k] if not moving[k] else motion_score(comp)
        small[k] = cv2.resize(comp, (sw, sh), interpolation=cv2.INTER_AREA)
        if np.all(np.isfinite(fitted)):  # where the fit failed, comp is the raw flow: all of it moves
            corners[k] = moving_corners_box(comp, gray_frames[k])
    return FlowSummary(
        pair_scores=pair,
        raw_scores=raw,
        camera_shift=shift,
        camera_moving=moving,
        small_flows=small,
        flow_size=(w, h),
        camera_transforms=transforms,
        camera_fit=fits,
        corner_boxes=corners,
    )
