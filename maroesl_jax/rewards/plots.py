"""Contact-pattern diagram in the style of the MA-ROESL paper's Fig. 4, drawn with OpenCV.

Four rows (FL, FR, RL, RR), a blue block wherever the foot is in stance, time on the x axis.
OpenCV is already a dependency (video analysis), so no plotting library is needed.
"""

from __future__ import annotations

import math
import os

import cv2
import numpy as np

from maroesl_jax.gait import FEET

STANCE_BGR = (180, 119, 31)  # a matplotlib-like blue (#1f77b4)
ROW_BG_BGR = (246, 246, 246)
TEXT_BGR = (40, 40, 40)
GRID_BGR = (200, 200, 200)
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _tick_step(duration_s: float) -> float:
    """A 1-2-5 tick spacing giving about 5-10 ticks."""
    raw = max(duration_s / 8.0, 1e-6)
    base = 10 ** math.floor(math.log10(raw))
    return next(m * base for m in (1, 2, 5, 10) if m * base >= raw)


def plot_contact_pattern(
    contacts,
    dt: float,
    path: str | None = None,
    title: str = "",
    *,
    start_s: float = 0.0,
    duration_s: float | None = None,
    width: int = 1000,
    row_height: int = 34,
) -> np.ndarray:
    """Draw contacts [T, 4] (bool, feet FL, FR, RL, RR) as four rows of stance blocks.

    start_s / duration_s select a time window (seconds); by default the whole sequence.
    Writes a PNG to `path` when given (folders are created) and returns the BGR image.
    """
    c = np.asarray(contacts).astype(bool)
    if c.ndim != 2 or c.shape[1] != 4:
        raise ValueError(f"contacts must be [T, 4] (feet {', '.join(FEET)}), got shape {c.shape}")
    if not dt > 0:
        raise ValueError(f"dt must be positive, got {dt}")
    first = max(int(round(start_s / dt)), 0)
    last = c.shape[0] if duration_s is None else min(c.shape[0], first + int(round(duration_s / dt)))
    c = c[first:last]
    if c.shape[0] == 0:
        raise ValueError(f"the window start {start_s} s, duration {duration_s} s holds no samples")

    left, right, top, bottom, gap = 56, 20, 44 if title else 16, 44, 8
    plot_w = width - left - right
    height = top + 4 * row_height + 3 * gap + bottom
    img = np.full((height, width, 3), 255, np.uint8)
    t0, span = first * dt, c.shape[0] * dt
    x_of = lambda t: int(round(left + (t - t0) / span * plot_w))  # noqa: E731

    if title:
        cv2.putText(img, title, (left, 28), _FONT, 0.65, TEXT_BGR, 1, cv2.LINE_AA)
    for row, foot in enumerate(FEET):
        y0 = top + row * (row_height + gap)
        cv2.rectangle(img, (left, y0), (left + plot_w, y0 + row_height), ROW_BG_BGR, -1)
        col = c[:, row]
        edges = np.flatnonzero(np.diff(np.concatenate([[0], col.astype(np.int8), [0]])))
        for a, b in zip(edges[0::2], edges[1::2]):  # stance runs [a, b)
            cv2.rectangle(
                img,
                (x_of(t0 + a * dt), y0),
                (max(x_of(t0 + b * dt) - 1, x_of(t0 + a * dt)), y0 + row_height),
                STANCE_BGR,
                -1,
            )
        cv2.putText(img, foot, (12, y0 + row_height // 2 + 6), _FONT, 0.55, TEXT_BGR, 1, cv2.LINE_AA)

    axis_y = top + 4 * row_height + 3 * gap + 6
    cv2.line(img, (left, axis_y), (left + plot_w, axis_y), TEXT_BGR, 1)
    step = _tick_step(span)
    tick = math.ceil(t0 / step - 1e-9) * step
    while tick <= t0 + span + 1e-9:
        x = x_of(tick)
        cv2.line(img, (x, axis_y), (x, axis_y + 5), TEXT_BGR, 1)
        label = f"{tick:.2f}".rstrip("0").rstrip(".")
        cv2.putText(img, label, (x - 4 * len(label), axis_y + 20), _FONT, 0.45, TEXT_BGR, 1, cv2.LINE_AA)
        tick += step
    cv2.putText(img, "time (s)", (left + plot_w - 70, axis_y + 36), _FONT, 0.45, TEXT_BGR, 1, cv2.LINE_AA)

    if path is not None:
        folder = os.path.dirname(os.path.abspath(path))
        os.makedirs(folder, exist_ok=True)
        if not cv2.imwrite(path, img):
            raise OSError(
                f"could not write the contact plot to {path} (use a .png path in a writable folder)"
            )
    return img
