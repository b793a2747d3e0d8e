"""`maroesl analyze --figure`: why the analysis read what it read, in one picture.

Top: frames from the part the gait was read from, with the subject's box (green) and the
window the legs were measured in (red). Middle: the front and rear legs' vertical motion
relative to the trunk, with the stride marked. Then the share of the legs' motion that one
sinusoid explains at each trial frequency (the analysis's spectrum) with the dominant frequency
and the stride. Bottom: the class probabilities, the evidence and the analysis's notes.
"""

from __future__ import annotations

import cv2
import numpy as np

from maroesl_jax.video import gait_read, limbs

WIDTH = 1280
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _frames_row(frames: np.ndarray, view, n: int = 4) -> np.ndarray:
    a, b = view.frames
    w = WIDTH // n
    tiles = []
    windows = limbs.follow_windows(view.boxes[a : max(a + 1, b - 1)], (frames.shape[2], frames.shape[1]))
    for i in np.linspace(a, max(a, b - 2), n).round().astype(int):
        im = frames[i].copy()
        x0, y0, x1, y1 = view.boxes[min(i, len(view.boxes) - 1)].round().astype(int)
        cv2.rectangle(im, (x0, y0), (x1, y1), (0, 200, 0), 2)
        x0, y0, x1, y1 = windows[min(i - a, len(windows) - 1)].round().astype(int)
        cv2.rectangle(im, (x0, y0), (x1, y1), (0, 0, 255), 1)
        h = int(round(im.shape[0] * w / im.shape[1]))
        tile = cv2.resize(im, (w, h), interpolation=cv2.INTER_AREA)
        cv2.putText(tile, f"frame {i}", (6, 18), FONT, 0.5, (0, 255, 255), 1, cv2.LINE_AA)
        tiles.append(tile)
    return np.hstack(tiles)


def _plot(curves, xs, title: str, marks=(), height: int = 200, xlabel: str = "") -> np.ndarray:
    """Line plot of [(values, colour, label)] over xs, with vertical marks [(x, colour, label)]."""
    img = np.full((height, WIDTH, 3), 255, np.uint8)
    left, right, top, bottom = 60, 20, 26, 30
    x0, x1, y0, y1 = left, WIDTH - right, top, height - bottom
    cv2.rectangle(img, (x0, y0), (x1, y1), (180, 180, 180), 1)
    allv = np.concatenate([np.asarray(c[0], np.float64) for c in curves]) if curves else np.zeros(1)
    lo, hi = float(np.nanmin(allv)), float(np.nanmax(allv))
    hi = hi if hi > lo else lo + 1.0
    xs = np.asarray(xs, np.float64)
    span = (xs[-1] - xs[0]) or 1.0

    def px(x, y):
        return int(x0 + (x - xs[0]) / span * (x1 - x0)), int(y1 - (y - lo) / (hi - lo) * (y1 - y0))

    for values, colour, label in curves:
        pts = np.array([px(x, y) for x, y in zip(xs, values)], np.int32)
        cv2.polylines(img, [pts], False, colour, 2, cv2.LINE_AA)
    for k, (x, colour, label) in enumerate(marks):
        if xs[0] <= x <= xs[-1]:
            X = px(x, lo)[0]
            cv2.line(img, (X, y0), (X, y1), colour, 1, cv2.LINE_AA)
            cv2.putText(
                img,
                label,
                (X + 4, y0 + 14 + 16 * (k % 2 if label else 0)),
                FONT,
                0.45,
                colour,
                1,
                cv2.LINE_AA,
            )
    legend = "   ".join(label for _, _, label in curves)
    cv2.putText(img, f"{title}   {legend}", (x0, 18), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    cv2.putText(img, f"{xs[0]:.2f}", (x0, height - 10), FONT, 0.42, (80, 80, 80), 1, cv2.LINE_AA)
    cv2.putText(
        img, f"{xs[-1]:.2f} {xlabel}", (x1 - 110, height - 10), FONT, 0.42, (80, 80, 80), 1, cv2.LINE_AA
    )
    return img


def _text(lines, height: int | None = None) -> np.ndarray:
    height = height or 22 * len(lines) + 14
    img = np.full((height, WIDTH, 3), 255, np.uint8)
    for k, line in enumerate(lines):
        cv2.putText(img, line[:170], (12, 22 + 22 * k), FONT, 0.5, (0, 0, 0), 1, cv2.LINE_AA)
    return img


def gait_figure(frames: np.ndarray, analysis, diag) -> np.ndarray:
    """The diagnostic picture (BGR, WIDTH wide) of one analysed clip (see the module doc)."""
    parts = []
    head = (
        f"{analysis.path}: {analysis.gait} (confidence {analysis.gait_confidence:.2f}"
        f"{', clear' if analysis.gait_is_clear() else ', unclear: learn asks for --gait'}), "
        f"stride {analysis.stride_hz:.2f} Hz, subject from {analysis.subject}"
    )
    parts.append(_text([head]))
    if diag.view is not None and diag.view.frames[1] - diag.view.frames[0] >= 2:
        parts.append(_frames_row(frames, diag.view))
    ev = analysis.evidence
    if diag.leg_cells is not None and len(diag.leg_cells) > 4:
        cells, fps = diag.leg_cells, diag.fps
        t = diag.t0 + np.arange(len(cells)) / fps
        front_v, rear_v = gait_read.end_signals(cells)
        strides = (
            [
                (diag.t0 + k / analysis.stride_hz, (120, 120, 120), "")
                for k in range(int((t[-1] - t[0]) * analysis.stride_hz) + 1)
            ]
            if analysis.stride_hz > 0
            else []
        )
        parts.append(
            _plot(
                [(front_v, (200, 60, 0), "front legs (blue)"), (rear_v, (0, 120, 220), "rear legs (orange)")],
                t,
                "legs' vertical motion relative to the trunk, px/frame; grey lines: one per stride",
                marks=strides,
                xlabel="s",
            )
        )
        pattern = cells.reshape(len(cells), -1)
        hi = min(gait_read.MAX_HZ, 0.45 * fps)
        lo = max(gait_read.MIN_HZ, 1.2 * fps / len(cells))
        if hi > lo:
            freqs = np.exp(np.linspace(np.log(lo), np.log(hi), 160))
            share = [gait_read.explained(pattern, fps, f) for f in freqs]
            marks = [(analysis.stride_hz, (0, 150, 0), f"stride {analysis.stride_hz:.2f} Hz")]
            if ev.get("dominant_hz"):
                marks.append((ev["dominant_hz"], (0, 0, 200), f"dominant {ev['dominant_hz']:.2f}"))
            parts.append(
                _plot(
                    [(np.asarray(share), (60, 60, 60), "")],
                    freqs,
                    "share of the legs' motion one sinusoid explains",
                    marks=marks,
                    xlabel="Hz",
                )
            )
    probs = ", ".join(
        f"{k} {v:.2f}" for k, v in sorted(analysis.gait_probabilities.items(), key=lambda kv: -kv[1])
    )
    lines = [f"class probabilities: {probs or 'none'}"] + [f"evidence: {x}" for x in gait_read.describe(ev)]
    lines += [f"note: {n}" for n in analysis.notes]
    parts.append(_text(lines))
    return np.vstack(
        [
            p if p.shape[1] == WIDTH else cv2.resize(p, (WIDTH, int(p.shape[0] * WIDTH / p.shape[1])))
            for p in parts
        ]
    )
