"""Cast shadows on a plain floor: moving, but not the subject.

A subject's shadow moves with its legs, so optical flow takes it for part of the subject: on a
plain floor lit from the side (simulator renders, a studio, a sunny road) the flow's box then
reaches out over the shadow, and what lies in its front and rear halves is no longer the front
and rear legs. A cast shadow is the floor with less light: the floor's chromaticity at a lower
brightness (the shadow test of background subtraction, e.g. OpenCV's MOG2). Where the floor is
plain, its colour is that of the picture's border, which a subject seldom covers; where it is
textured, few pixels match one colour and nothing is taken for a shadow. A subject of the
floor's own chromaticity (a grey robot on a grey floor) is lost with the shadows: where the mask
is mostly empty the flow's boxes stay as they are.
"""

from __future__ import annotations

import cv2
import numpy as np

from maroesl_jax.video.subject import one_size_boxes

CHROMA_TOL = 0.04  # L1 distance of (b, g, r) / (b + g + r) from the floor's, for a bright pixel
CHROMA_NOISE = 6.0  # grey levels: a dark pixel's chromaticity is noisier by this over its brightness
DARKER = (0.15, 0.85)  # brightness / the floor's: a shadow (darker still: a black leg, kept)
MIN_FLOOR_V = 40.0  # a floor this dark shows no shadows
BORDER = 0.05  # share of the picture's height (bottom) and width (sides) that shows the floor
SAMPLES = 31


def floor_colour(frames: np.ndarray) -> np.ndarray | None:
    """BGR median over the bottom and side bands of frames spread over the clip, or None
    where that band is not one colour (a textured floor: no shadow test) or too dark."""
    n, h, w = frames.shape[:3]
    idx = np.linspace(0, n - 1, min(n, SAMPLES)).round().astype(int)
    bh, bw = max(2, int(h * BORDER)), max(2, int(w * BORDER))
    sample = frames[idx].astype(np.float32)
    band = np.concatenate(
        [
            sample[:, -bh:].reshape(-1, 3),
            sample[:, h // 2 :, :bw].reshape(-1, 3),
            sample[:, h // 2 :, -bw:].reshape(-1, 3),
        ]
    )
    ref = np.median(band, axis=0)
    if ref.max() < MIN_FLOOR_V:
        return None
    # One colour: most of the band within the chroma tolerance and 15 % of the brightness.
    near = (_chroma_distance(band, ref) < CHROMA_TOL) & (np.abs(band.max(-1) / ref.max() - 1) < 0.15)
    return ref if near.mean() > 0.6 else None


def _chroma_distance(pixels: np.ndarray, ref: np.ndarray) -> np.ndarray:
    c = pixels / (pixels.sum(-1, keepdims=True) + 1e-3)
    return np.abs(c - ref / ref.sum()).sum(-1)


def _floor_chroma(pixels: np.ndarray, ref: np.ndarray) -> np.ndarray:
    """Whether pixels have the floor's chromaticity, to within what their brightness allows
    (compression noise of a few grey levels weighs more in a dark pixel's ratios)."""
    tol = CHROMA_TOL + CHROMA_NOISE / np.maximum(pixels.max(-1), 1.0)
    return _chroma_distance(pixels, ref) < tol


def _floor_rows(frame: np.ndarray, floor: np.ndarray) -> int:
    """The first row from the top where both side bands show the floor (lit or shaded): what is
    above it (a sky, a wall) is no floor, and its colour says nothing of the subject."""
    h, w = frame.shape[:2]
    bw = max(2, int(w * BORDER))
    px = frame.astype(np.float32)
    sides = np.concatenate([px[:, :bw], px[:, -bw:]], 1)
    ratio = sides.max(-1) / float(floor.max())  # a black sky has any chromaticity at all
    ok = ((_chroma_distance(sides, floor) < CHROMA_TOL) & (ratio > DARKER[0]) & (ratio < 1.15)).mean(1) > 0.8
    rows = np.flatnonzero(ok)
    return int(rows[0]) if len(rows) else h


def subject_mask(frame: np.ndarray, floor: np.ndarray, box: tuple[int, int, int, int] | None = None):
    """[H, W] bool (or that of the crop box = (xa, ya, xb, yb)): below the floor's top, what is
    neither the floor nor its shadow."""
    h, w = frame.shape[:2]
    xa, ya, xb, yb = box if box is not None else (0, 0, w, h)
    px = frame[ya:yb, xa:xb].astype(np.float32)
    ratio = px.max(-1) / float(floor.max())
    mask = ~(_floor_chroma(px, floor) & (ratio > DARKER[0]) & (ratio < 1.15))
    mask[: max(0, _floor_rows(frame, floor) - ya)] = False
    return cv2.morphologyEx(mask.astype(np.uint8), cv2.MORPH_OPEN, np.ones((2, 2), np.uint8)) > 0


MIN_PIXELS = 20  # a mask smaller than this inside the box shows no subject
MASK_FOUND = 0.5  # share of pairs with a mask, to narrow the boxes at all


def _masked_points(frames, boxes, floor):
    """Per flow pair k: (xs, ys) of the subject mask of frame k + 1 inside box k (working px),
    or None."""
    h, w = frames.shape[1:3]
    for k, (x0, y0, x1, y1) in enumerate(boxes):
        if not np.all(np.isfinite([x0, y0, x1, y1])):
            yield None
            continue
        xa, xb = int(max(0, np.floor(x0))), int(min(w, np.ceil(x1)))
        ya, yb = int(max(0, np.floor(y0))), int(min(h, np.ceil(y1)))
        if xb - xa < 2 or yb - ya < 2:
            yield None
            continue
        ys, xs = np.nonzero(subject_mask(frames[k + 1], floor, (xa, ya, xb, yb)))
        yield (xs + xa, ys + ya) if len(xs) >= MIN_PIXELS else None


def on_plain_floor(frames: np.ndarray, boxes: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(boxes, feet) of the subject on a plain floor, or None where the floor is not plain.

    frames: [T, H, W, 3] BGR; boxes: [T-1, 4] the flow's boxes per pair (frame px).
    boxes: narrowed to what inside the flow's box is neither floor nor its shadow, at its left,
      right and bottom edges (the top is the flow's: above the floor's top colour says nothing).
    feet: [T-1, 2] height (px, up) of the lowest point of the subject's right and left halves
      (split at the middle of the narrowed, smoothed box), NaN where no mask. In a side view the
      lowest point of each half is its lowest foot: it rises only when that foot swings, so front
      and rear rise together in a pronk or pace (as far as the near legs show) and in turn in a
      bound or trot.
    """
    floor = floor_colour(frames)
    if floor is None:
        return None
    points = list(_masked_points(frames, boxes, floor))
    if sum(p is not None for p in points) < MASK_FOUND * len(points):
        return None  # mostly no subject apart from floor and shadow (a grey robot on a grey floor)
    narrowed = np.array(boxes, np.float64)
    for k, pts in enumerate(points):
        if pts is not None:
            xs, ys = pts
            lo, hi = np.percentile(xs, [1, 99])
            narrowed[k, 0], narrowed[k, 2], narrowed[k, 3] = lo, hi + 1, np.percentile(ys, 99.5) + 1
    steady, _ = one_size_boxes(narrowed)
    if steady is None:
        return None
    feet = np.full((len(boxes), 2), np.nan)
    for k, pts in enumerate(points):
        if pts is None:
            continue
        xs, ys = pts
        right = xs > 0.5 * (steady[k, 0] + steady[k, 2])
        if right.sum() > 5 and (~right).sum() > 5:
            feet[k] = -np.percentile(ys[right], 98), -np.percentile(ys[~right], 98)
    return steady, feet
