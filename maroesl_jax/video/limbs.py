"""Leg motion relative to the trunk, measured in a window that follows the subject.

The first pass (flow.summarize_flow + analysis.track_subject) finds where the subject is on a
coarse grid; a small subject in a wide shot covers a few dozen cells there. This second pass
cuts a fixed-size window around the subject from the working frames, so the body fills it at
the best resolution the clip has, and measures every flow against the trunk's own motion (a
RANSAC similarity fit to the upper part of the window). What is left in the lower part is the
legs: a swinging leg moves forwards relative to the trunk, a leg in stance backwards, whatever
the camera did (static, panning, or tracking the subject).
"""

from __future__ import annotations

import dataclasses

import cv2
import numpy as np

from maroesl_jax.video import flow as flowlib

WINDOW_OUT_WIDTH = 192  # px of the resampled window: ~150 px of body length
WINDOW_MARGIN = (1.25, 1.35)  # window / subject box (width, height): room for the legs' reach
TRUNK_SHARE = 0.42  # upper share of the subject box taken by the trunk
GRID = (6, 3)  # leg cells (columns, rows) of the lower part of the box


@dataclasses.dataclass(frozen=True)
class LegMotion:
    """Per flow pair (T-1) of a clip.

    cells: [T-1, rows, cols, 2] mean leg flow relative to the trunk (px of the window, per
      frame), columns ordered from the rear to the front of the body once `forward` is known.
    forward: +1 when the subject faces image right, -1 left (from the swing direction).
    """

    cells: np.ndarray
    forward: int


def follow_windows(boxes_px: np.ndarray, frame_wh: tuple[int, int]) -> np.ndarray:
    """[T-1, 4] fixed-size windows (x0, y0, x1, y1, working px) centred on each subject box."""
    w = np.nanmedian(boxes_px[:, 2] - boxes_px[:, 0]) * WINDOW_MARGIN[0]
    h = np.nanmedian(boxes_px[:, 3] - boxes_px[:, 1]) * WINDOW_MARGIN[1]
    w, h = min(w, frame_wh[0]), min(h, frame_wh[1])
    cx = 0.5 * (boxes_px[:, 0] + boxes_px[:, 2])
    cy = 0.5 * (boxes_px[:, 1] + boxes_px[:, 3])
    cx = np.clip(cx, w / 2, frame_wh[0] - w / 2)
    cy = np.clip(cy, h / 2, frame_wh[1] - h / 2)
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)


def _cut(gray: np.ndarray, window: np.ndarray, out_wh: tuple[int, int]) -> np.ndarray:
    x0, y0, x1, y1 = window
    sx, sy = out_wh[0] / (x1 - x0), out_wh[1] / (y1 - y0)
    m = np.float32([[sx, 0, -x0 * sx], [0, sy, -y0 * sy]])
    return cv2.warpAffine(
        gray, m, out_wh, flags=cv2.INTER_AREA if sx < 1 else cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
    )


def _trunk_motion(flow: np.ndarray, gray: np.ndarray, rows: tuple[int, int]) -> np.ndarray:
    """[H, W, 2] field of the trunk's rigid motion: RANSAC similarity fit to the trunk band."""
    m, _ = flowlib.fit_camera_motion(flow, gray, "similarity", rows=rows)
    if m is None:
        band = flow[rows[0] : rows[1]].reshape(-1, 2)
        return np.broadcast_to(np.median(band, 0), flow.shape).astype(np.float32)
    return flowlib.motion_field(m, flow.shape[1], flow.shape[0])


def leg_motion(
    gray_frames: np.ndarray,
    boxes_px: np.ndarray,
    params: flowlib.FarnebackParams = flowlib.FarnebackParams(),
    out_width: int = WINDOW_OUT_WIDTH,
) -> LegMotion:
    """Measure the legs of the subject in `gray_frames` [T, H, W] inside the boxes [T-1, 4]."""
    n = len(gray_frames) - 1
    frame_wh = (gray_frames.shape[2], gray_frames.shape[1])
    windows = follow_windows(boxes_px, frame_wh)
    ww, wh = windows[0, 2] - windows[0, 0], windows[0, 3] - windows[0, 1]
    out_wh = (out_width, max(32, int(round(out_width * wh / ww))))
    # Box rows inside the window: the trunk band and the leg band.
    top = (1 - 1 / WINDOW_MARGIN[1]) / 2 * out_wh[1]
    box_h = out_wh[1] / WINDOW_MARGIN[1]
    trunk_rows = (int(top), int(top + TRUNK_SHARE * box_h))
    leg_y0, leg_y1 = int(top + TRUNK_SHARE * box_h), int(min(out_wh[1], top + box_h * 1.08))
    left = (1 - 1 / WINDOW_MARGIN[0]) / 2 * out_wh[0]
    box_w = out_wh[0] / WINDOW_MARGIN[0]
    xs = np.linspace(left, left + box_w, GRID[0] + 1).round().astype(int)
    ys = np.linspace(leg_y0, leg_y1, GRID[1] + 1).round().astype(int)
    cells = np.zeros((n, GRID[1], GRID[0], 2), np.float32)
    for k in range(n):
        a = _cut(gray_frames[k], windows[k], out_wh)
        b = _cut(gray_frames[k + 1], windows[k], out_wh)  # same window: motion within it
        f = flowlib.dense_flow(a, b, params)
        field = _trunk_motion(f, a, trunk_rows)
        rel = f - field
        for r in range(GRID[1]):
            for c in range(GRID[0]):
                cells[k, r, c] = rel[ys[r] : ys[r + 1], xs[c] : xs[c + 1]].reshape(-1, 2).mean(0)
    u = cells[..., 0]
    # Swing is fast and short, stance slow and long: the legs' relative motion is skewed
    # towards the way the body faces.
    forward = 1 if float(np.sum(u**3)) >= 0 else -1
    if forward < 0:
        cells = cells[:, :, ::-1].copy()
        cells[..., 0] *= -1
    return LegMotion(cells=cells, forward=forward)
