"""A mirror image of the subject in the floor, found by its motion, and cut off the subject box.

A shiny floor (a lab's, a wet street, a render's reflective plane) shows the subject upside down
under its own feet. Against a background model that copy differs from the empty floor as much
as the subject does, so the silhouette's box takes it in: in our renders with reflections, the
box reached about one subject height below the feet, and the leg band (limbs.leg_motion) lay on
the copy instead of the legs.

A mirror keeps horizontal motion and reverses vertical motion: a foot that swings forward and up
has a copy that swings forward and down. So about the ground line, the flow below is the flow
above turned upside down with its vertical part negated. Legs and trunk (thigh against shank,
say) have no such symmetry in both parts at once.
"""

from __future__ import annotations

import numpy as np

from maroesl_jax.video import flow as flowlib
from maroesl_jax.video import limbs

# Both correlations at least this. 60 random-view renders (session 18): 0.19-0.68 at the feet with
# a reflection under a still camera, at most 0.17 anywhere in the box without one. Over 120: cuts on
# 15 of the 64 clips with a reflection (most of those under pans are missed) and on 0 of 56 without.
MIRROR_MIN = 0.2
WINDOW_WIDTH = 96  # px: the test needs the shapes of legs, not their detail
MAX_PAIRS = 60
KEEP_SHARE = 0.9  # a mirror line this low in the box: the copy is mostly outside it already


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum() + 1e-9))


def _centred_windows(boxes: np.ndarray) -> np.ndarray:
    """[N, 4] windows of one size centred on the boxes, unlike limbs.follow_windows not held
    inside the frame: a box with a reflection reaches the frame's bottom, and a window moved up
    would put the box's rows elsewhere than the test reads them (limbs._cut pads the outside)."""
    w = np.median(boxes[:, 2] - boxes[:, 0]) * limbs.WINDOW_MARGIN[0]
    h = np.median(boxes[:, 3] - boxes[:, 1]) * limbs.WINDOW_MARGIN[1]
    cx, cy = 0.5 * (boxes[:, 0] + boxes[:, 2]), 0.5 * (boxes[:, 1] + boxes[:, 3])
    return np.stack([cx - w / 2, cy - h / 2, cx + w / 2, cy + h / 2], 1)


def _in_window(m: np.ndarray, window: np.ndarray, out_wh: tuple[int, int]) -> np.ndarray:
    """The 2x3 frame-pixel map m as a map of the window's pixels (limbs._cut's scaling)."""
    x0, y0, x1, y1 = window
    sx, sy = out_wh[0] / (x1 - x0), out_wh[1] / (y1 - y0)
    to_win = np.array([[sx, 0, -x0 * sx], [0, sy, -y0 * sy], [0, 0, 1]])
    full = np.vstack([m, [0, 0, 1]])
    return (to_win @ full @ np.linalg.inv(to_win))[:2]


def _window_flows(gray: np.ndarray, boxes: np.ndarray, camera: np.ndarray | None):
    """([K, H, W] horizontal, [K, H, W] vertical flow in a window that follows the subject, the
    box's top row and height in window rows) for up to MAX_PAIRS pairs spread over the clip. The
    camera's motion (camera: [T-1, 2, 3] frame-pixel maps) is taken out; with none, the
    window's median flow."""
    windows = _centred_windows(boxes)
    ww, wh = windows[0, 2] - windows[0, 0], windows[0, 3] - windows[0, 1]
    out_wh = (WINDOW_WIDTH, max(32, int(round(WINDOW_WIDTH * wh / ww))))
    picks = np.unique(np.linspace(0, len(boxes) - 1, min(MAX_PAIRS, len(boxes))).round().astype(int))
    if camera is not None:
        picks = picks[np.isfinite(camera[picks]).all(axis=(1, 2))]
    u, v = [], []
    for k in picks:
        a = limbs._cut(gray[k], windows[k], out_wh)
        b = limbs._cut(gray[k + 1], windows[k], out_wh)
        f = flowlib.dense_flow(a, b)
        if camera is None:
            f = f - np.median(f.reshape(-1, 2), axis=0)
        else:
            f = f - flowlib.motion_field(_in_window(camera[k], windows[k], out_wh), *out_wh)
        u.append(f[..., 0])
        v.append(f[..., 1])
    height = out_wh[1] / limbs.WINDOW_MARGIN[1]
    top = (out_wh[1] - height) / 2
    if not u:
        return None, None, top, height
    return np.stack(u), np.stack(v), top, height


def mirror_line(
    gray: np.ndarray, boxes: np.ndarray, camera: np.ndarray | None = None
) -> tuple[float | None, float]:
    """(share of the box height where the floor mirrors the subject, or None; the mirror score).

    gray: [T, H, W] frames; boxes: [T-1, 4] (x0, y0, x1, y1) subject boxes of the pairs, frame px;
    camera: [T-1, 2, 3] the camera's maps from each frame's pixels to the next one's (None: still).
    The score at a trial ground line is the smaller of two correlations between the flow above
    the line, flipped upside down, and the flow below it: of the horizontal parts, and of the
    vertical parts with one sign reversed. Lines in the upper 30 % of the box are not tried (the
    subject's own body is above its ground line)."""
    if len(boxes) < 2 or not np.isfinite(boxes).all():
        return None, 0.0
    u, v, top, height = _window_flows(gray, boxes, camera)
    if u is None:
        return None, 0.0
    rows = u.shape[1]
    best, best_row = -1.0, None
    for yg in range(int(top + 0.3 * height), rows - 3):
        depth = min(yg - int(top), rows - 1 - yg, int(0.5 * height))
        if depth < 3:
            continue
        above, below = slice(yg - depth, yg), slice(yg + 1, yg + 1 + depth)
        score = min(
            _corr(u[:, above][:, ::-1], u[:, below]),
            -_corr(v[:, above][:, ::-1], v[:, below]),
        )
        if score > best:
            best, best_row = score, yg
    if best_row is None or best < MIRROR_MIN:
        return None, max(best, 0.0)
    return (best_row - top) / height, best


def cut_boxes(boxes: np.ndarray, share: float) -> np.ndarray:
    """The boxes [N, 4] with their bottom moved up to `share` of their height."""
    out = np.array(boxes, dtype=np.float64)
    out[:, 3] = out[:, 1] + share * (out[:, 3] - out[:, 1])
    return out
