"""Frames of a moving camera warped onto one canvas, where the scene stands still.

A hand-held phone sways and zooms, a tracking shot pans with the subject: no pixel of the frame
shows the same thing all clip long, so the background model of `subject` has nothing to take a
median of. Chained, the camera's own frame-to-frame transforms (flow.FlowSummary's RANSAC fits)
map every frame onto the middle one's pixels; on that canvas the background stands still and the
subject moves over it, and the background model works again, for a camera that stays in place
(see MAX_CANVAS).
"""

from __future__ import annotations

import cv2
import numpy as np

# Canvas side / frame side. One similarity per frame stabilizes a camera that stays in place
# (a hand's sway, a zoom, a tripod's turn); a camera that travels (a dolly, a tracking shot) sees
# the floor in perspective, which no single transform holds still: the floor's residue would join
# the silhouettes (our panning renders: canvases of 1.45-1.7 frames, legs misread). Those keep
# the flow boxes.
MAX_CANVAS = 1.3
BORDER_PX = 3  # frame edges on the canvas are resampled: left out of the comparison


def _h(m: np.ndarray) -> np.ndarray:
    return np.vstack([np.asarray(m, np.float64), [0.0, 0.0, 1.0]])


def to_reference(transforms: np.ndarray, ref: int | None = None) -> np.ndarray:
    """[T, 3, 3] maps from each frame's pixels to frame `ref`'s (default: the middle one), given
    the [T-1, 2, 3] maps from frame k to frame k+1 (all NaN if one of those is)."""
    n = len(transforms) + 1
    ref = n // 2 if ref is None else ref
    if not np.all(np.isfinite(transforms)):  # a pair without a camera fit breaks the chain
        return np.full((n, 3, 3), np.nan)
    out = np.zeros((n, 3, 3))
    out[ref] = np.eye(3)
    for k in range(ref - 1, -1, -1):  # k -> k+1 -> ... -> ref
        out[k] = out[k + 1] @ _h(transforms[k])
    for k in range(ref + 1, n):  # k -> k-1 -> ... -> ref
        out[k] = out[k - 1] @ np.linalg.inv(_h(transforms[k - 1]))
    return out


def canvas(maps: np.ndarray, width: int, height: int) -> tuple[np.ndarray, tuple[int, int]] | None:
    """(maps shifted onto a canvas holding every frame, (canvas width, height)), or None when the
    camera travels so far that the canvas would pass MAX_CANVAS frames a side."""
    corners = np.float64([[0, 0, 1], [width, 0, 1], [0, height, 1], [width, height, 1]]).T
    pts = np.einsum("tij,jc->tic", maps, corners)
    xy = pts[:, :2] / pts[:, 2:3]
    x0, y0 = np.floor(xy[:, 0].min()), np.floor(xy[:, 1].min())
    x1, y1 = np.ceil(xy[:, 0].max()), np.ceil(xy[:, 1].max())
    if (
        not np.all(np.isfinite([x0, y0, x1, y1]))
        or (x1 - x0) > MAX_CANVAS * width
        or (y1 - y0) > MAX_CANVAS * height
    ):
        return None
    shift = np.array([[1.0, 0.0, -x0], [0.0, 1.0, -y0], [0.0, 0.0, 1.0]])
    return shift @ maps, (int(x1 - x0), int(y1 - y0))


def warp_frames(gray: np.ndarray, maps: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """[T, Hc, Wc] float32 frames on the canvas, NaN where a frame has no pixel (or its border)."""
    h, w = gray.shape[1:3]
    inside = np.zeros((h, w), np.uint8)
    inside[BORDER_PX : h - BORDER_PX, BORDER_PX : w - BORDER_PX] = 1
    out = np.empty((len(gray), size[1], size[0]), np.float32)
    for k, (g, m) in enumerate(zip(gray, maps)):
        out[k] = cv2.warpPerspective(g.astype(np.float32), m, size, flags=cv2.INTER_LINEAR)
        valid = cv2.warpPerspective(inside, m, size, flags=cv2.INTER_NEAREST)
        out[k][valid == 0] = np.nan
    return out


def box_to_frame(box: np.ndarray, frame_to_canvas: np.ndarray) -> np.ndarray:
    """(x0, y0, x1, y1) on the canvas -> the bounding box of its corners in the frame's pixels."""
    x0, y0, x1, y1 = box
    corners = np.float64([[x0, y0, 1], [x1, y0, 1], [x0, y1, 1], [x1, y1, 1]]).T
    p = np.linalg.inv(frame_to_canvas) @ corners
    xy = p[:2] / p[2]
    return np.array([xy[0].min(), xy[1].min(), xy[0].max(), xy[1].max()])


def box_to_canvas(box: np.ndarray, frame_to_canvas: np.ndarray) -> np.ndarray:
    return box_to_frame(box, np.linalg.inv(frame_to_canvas))


def map_boxes(boxes: np.ndarray, maps: np.ndarray, to_canvas: bool) -> np.ndarray:
    """[N, 4] boxes of frames 0..N-1 onto the canvas or back (box k by map min(k, T-1), so the
    T-1 boxes of frame pairs go by their first frame); NaN boxes stay NaN."""
    move = box_to_canvas if to_canvas else box_to_frame
    return np.array(
        [move(b, maps[min(k, len(maps) - 1)]) if np.all(np.isfinite(b)) else b for k, b in enumerate(boxes)]
    )
