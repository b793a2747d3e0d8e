"""Where the subject is in each frame: its silhouette against a background model.

With a camera that stands still, the median of frames spread over the clip is the empty scene
(a subject that moves on is elsewhere in most of them), and what differs from it is the
subject: trunk, legs in stance and in swing alike, with crisp edges. Optical flow alone sees
only what moves and smears it over its window, so its boxes are loose and miss the planted
legs. Overlays drawn on the frames (a path line, a marker) are thin and are opened away. A
floor that mirrors the subject adds its copy below the feet to the silhouette: video.reflection
finds it by its motion and the analysis cuts it off the box.

A camera that moves (pan, tracking shot) has no single background: frames stabilized onto one
canvas give it one while the camera stays in place (video.stabilize); a camera that follows the
subject further is left with the corners that do not move with the background.
"""

from __future__ import annotations

import warnings

import cv2
import numpy as np
from scipy import ndimage

from maroesl_jax.video import stabilize

BACKGROUND_SAMPLES = 61
MIN_CONTRAST = 15.0  # grey levels: sensor noise and compression stay under this
STATIC_SHARE = 0.3  # camera compensated in fewer pairs than this: a static camera


def background(gray: np.ndarray) -> np.ndarray:
    """[H, W] float32 median of up to BACKGROUND_SAMPLES frames spread over the clip (NaN pixels,
    off a stabilized frame, are left out; NaN where no frame has the pixel)."""
    idx = np.linspace(0, len(gray) - 1, min(len(gray), BACKGROUND_SAMPLES)).round().astype(int)
    sample = gray[idx].astype(np.float32)
    if not np.isnan(sample).any():
        return np.median(sample, axis=0)
    with warnings.catch_warnings():  # all-NaN pixels: nobody saw them, and they stay NaN
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmedian(sample, axis=0)


def foreground_masks(gray: np.ndarray, bg: np.ndarray) -> np.ndarray:
    """[T, H, W] uint8 masks of what differs from the background (nothing where either is NaN)."""
    diff = np.nan_to_num(np.abs(gray.astype(np.float32) - bg[None]), nan=0.0)
    diff = np.stack([cv2.GaussianBlur(d, (0, 0), 1.0) for d in diff])
    med = float(np.median(diff))
    thr = max(MIN_CONTRAST, med + 6.0 * 1.4826 * float(np.median(np.abs(diff - med))))
    close, opening = np.ones((5, 5), np.uint8), np.ones((3, 3), np.uint8)
    out = np.empty(diff.shape, np.uint8)
    for k, d in enumerate(diff):
        m = (d > thr).astype(np.uint8)
        out[k] = cv2.morphologyEx(cv2.morphologyEx(m, cv2.MORPH_OPEN, opening), cv2.MORPH_CLOSE, close)
    return out


def _subject_component(mask: np.ndarray, near: np.ndarray | None):
    """(x0, y0, x1, y1) of the largest blob of `mask`, preferring blobs that overlap `near`,
    with the smaller blobs beside it (a leg cut off at the knee) joined in."""
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask)
    if n <= 1:
        return None
    area = stats[1:, cv2.CC_STAT_AREA].astype(np.float64)
    if near is not None and np.all(np.isfinite(near)):
        x0, y0, x1, y1 = near
        bx0, by0 = stats[1:, 0], stats[1:, 1]
        bx1, by1 = bx0 + stats[1:, 2], by0 + stats[1:, 3]
        overlap = (np.minimum(bx1, x1) > np.maximum(bx0, x0)) & (np.minimum(by1, y1) > np.maximum(by0, y0))
        area = area * np.where(overlap, 1.0, 0.25)
    j = int(np.argmax(area))
    if stats[1 + j, cv2.CC_STAT_AREA] < 12:
        return None
    x, y, w, h = stats[1 + j, :4]
    box = [x, y, x + w, y + h]
    for i in range(n - 1):
        if i == j or stats[1 + i, cv2.CC_STAT_AREA] < 4:
            continue
        cx, cy = stats[1 + i, 0] + stats[1 + i, 2] / 2, stats[1 + i, 1] + stats[1 + i, 3] / 2
        if x - 0.1 * w <= cx <= x + 1.1 * w and y <= cy <= y + 1.6 * h:
            box = [
                min(box[0], stats[1 + i, 0]),
                min(box[1], stats[1 + i, 1]),
                max(box[2], stats[1 + i, 0] + stats[1 + i, 2]),
                max(box[3], stats[1 + i, 1] + stats[1 + i, 3]),
            ]
    return np.asarray(box, np.float64)


def _component_boxes(masks: np.ndarray, near_boxes: np.ndarray | None) -> np.ndarray:
    """[T, 4] subject boxes of each mask (NaN where none), near the given boxes if any."""
    n = len(masks)
    boxes = np.full((n, 4), np.nan)
    for k in range(n):
        near = None
        if near_boxes is not None and len(near_boxes):
            near = near_boxes[min(k, len(near_boxes) - 1)]
        b = _subject_component(masks[k], near)
        if b is not None:
            boxes[k] = b
    return boxes


def silhouette_boxes(gray: np.ndarray, flow_boxes: np.ndarray | None = None, smooth: int = 5):
    """([T, 4] boxes (x0, y0, x1, y1) in `gray` pixels, found share) from the background model.

    flow_boxes: [T-1, 4] boxes of the moving subject from the flow (same pixels), to choose
    among blobs. The box size is held at its typical value over the clip (the subject's size
    in a side view barely changes); the centre follows the silhouette. None if fewer than a
    fifth of the frames show a subject.
    """
    boxes = _component_boxes(foreground_masks(gray, background(gray)), flow_boxes)
    return one_size_boxes(boxes, smooth)


def stabilized_boxes(gray: np.ndarray, transforms: np.ndarray, flow_boxes: np.ndarray, smooth: int = 5):
    """silhouette_boxes for a moving camera: the background model on the stabilized canvas
    (video.stabilize), boxes mapped back to each frame. (None, 0.0) when the camera travels too
    far for one canvas, or the subject does not move over the background there."""
    h, w = gray.shape[1:3]
    placed = stabilize.canvas(stabilize.to_reference(transforms), w, h)
    if placed is None:
        return None, 0.0
    maps, size = placed
    near = stabilize.map_boxes(flow_boxes, maps, to_canvas=True)
    warped = stabilize.warp_frames(gray, maps, size)
    on_canvas = _component_boxes(foreground_masks(warped, background(warped)), near)
    # A subject that stays in one place over the background is part of the median: no model.
    centre = 0.5 * (on_canvas[:, 0] + on_canvas[:, 2])
    if not np.isfinite(centre).any() or not np.nanstd(centre) > 0.3 * np.nanmedian(
        on_canvas[:, 2] - on_canvas[:, 0]
    ):
        return None, 0.0
    boxes = stabilize.map_boxes(on_canvas, maps, to_canvas=False)
    return one_size_boxes(boxes, smooth)


def one_size_boxes(boxes: np.ndarray, smooth: int = 5):
    """([N, 4] boxes of one size following the boxes [N, 4] of N frames or frame pairs (NaN where
    none), found share); (None, share) when fewer than a fifth have one. The size is the 80th
    percentile of the found boxes' (a box that misses a limb is smaller, not larger)."""
    boxes = np.asarray(boxes, np.float64)
    n = len(boxes)
    found = np.isfinite(boxes[:, 0])
    if found.sum() < max(3, n // 5):
        return None, float(found.mean())
    w = float(np.percentile((boxes[:, 2] - boxes[:, 0])[found], 80))
    h = float(np.percentile((boxes[:, 3] - boxes[:, 1])[found], 80))
    return steady_boxes((boxes[:, 0] + boxes[:, 2]) / 2, boxes[:, 3], found, w, h, smooth), float(
        found.mean()
    )


def steady_boxes(
    centre_x: np.ndarray, bottom: np.ndarray, found: np.ndarray, width: float, height: float, smooth: int
) -> np.ndarray:
    """[T, 4] boxes of one size whose centre and bottom follow the frames where the subject was
    found, filled in between and median-filtered over `smooth` frames (single frames glitch)."""
    n = len(found)
    idx = np.arange(n)
    cx = np.interp(idx, idx[found], centre_x[found])
    bot = np.interp(idx, idx[found], bottom[found])
    win = max(1, min(smooth, n) | 1)
    cx = ndimage.median_filter(cx, win, mode="nearest")
    bot = ndimage.median_filter(bot, win, mode="nearest")
    return np.stack([cx - width / 2, bot - height, cx + width / 2, bot], axis=1)
