"""Images for the VLM and for people: frame grids (SDS-style) and the selection figure (Fig. 3).

Drawn with OpenCV and numpy only (no matplotlib); PNGs are written with cv2.imwrite.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Sequence

import cv2
import numpy as np

MOTION_BGR = (40, 40, 220)  # red: motion-aware picks
UNIFORM_BGR = (200, 120, 30)  # blue: uniform picks
FILL_BGR = (40, 160, 240)  # orange: gap-fill picks of the motion-aware selection
_FONT = cv2.FONT_HERSHEY_SIMPLEX


def _label(
    img: np.ndarray, text: str, org: tuple[int, int], scale: float = 0.4, color=(255, 255, 255), bg=(0, 0, 0)
) -> None:
    """Text with a filled background box, legible on any frame."""
    (w, h), base = cv2.getTextSize(text, _FONT, scale, 1)
    x, y = org
    cv2.rectangle(img, (x, y - h - 3), (x + w + 4, y + base), bg, -1)
    cv2.putText(img, text, (x + 2, y - 1), _FONT, scale, color, 1, cv2.LINE_AA)


def make_grid(
    frames: Sequence[np.ndarray] | np.ndarray,
    indices: Sequence[int] | None = None,
    cols: int | None = None,
    tile_width: int | None = None,
    labels: bool = True,
    pad: int = 2,
    fps: float | None = None,
) -> np.ndarray:
    """Tile frames (BGR) into one image, row-major, optional frame-index labels.

    frames: the frames to tile (already selected), or all frames with `indices` choosing them.
    cols: tiles per row (default: near-square). tile_width: pixels per tile (default: the
    frame width, shrunk so the grid is at most 2048 px wide). Labels show "#index" and, with
    fps, the time in seconds: the VLM sees the order and the spacing of the frames.
    """
    frames = np.asarray(frames) if not isinstance(frames, np.ndarray) else frames
    if indices is not None:
        idx = [int(i) for i in indices]
        tiles = [frames[i] for i in idx]
    else:
        tiles = list(frames)
        idx = list(range(len(tiles)))
    if not tiles:
        raise ValueError("make_grid needs at least one frame")
    n = len(tiles)
    cols = cols or int(math.ceil(math.sqrt(n)))
    rows = int(math.ceil(n / cols))
    h0, w0 = tiles[0].shape[:2]
    tw = tile_width or min(w0, max(32, (2048 - pad * (cols + 1)) // cols))
    th = max(1, int(round(h0 * tw / w0)))
    grid = np.full((rows * th + (rows + 1) * pad, cols * tw + (cols + 1) * pad, 3), 255, np.uint8)
    for j, (tile, fi) in enumerate(zip(tiles, idx)):
        r, c = divmod(j, cols)
        y, x = pad + r * (th + pad), pad + c * (tw + pad)
        t = tile if tile.ndim == 3 else cv2.cvtColor(tile, cv2.COLOR_GRAY2BGR)
        grid[y : y + th, x : x + tw] = cv2.resize(t, (tw, th), interpolation=cv2.INTER_AREA)
        if labels:
            text = f"#{fi}" if fps is None else f"#{fi} {fi / fps:.2f}s"
            _label(grid, text, (x + 2, y + 14), scale=max(0.3, min(0.5, tw / 300)))
    return grid


def _thumb_row(frames, indices, reasons, width: int, color, title: str, fps: float | None) -> np.ndarray:
    k = len(indices)
    per_row = min(k, 16)
    tiles = []
    for i, fi in enumerate(indices):
        tile = frames[int(fi)].copy()
        edge = FILL_BGR if reasons is not None and reasons[i] != "motion" else color
        cv2.rectangle(tile, (0, 0), (tile.shape[1] - 1, tile.shape[0] - 1), edge, max(2, tile.shape[1] // 60))
        tiles.append(tile)
    tw = (width - 2 * (per_row + 1)) // per_row
    grid = make_grid(tiles, cols=per_row, tile_width=tw, labels=False)
    # Label with the real frame indices (make_grid numbered the tiles 0..k-1).
    th = int(round(frames[0].shape[0] * tw / frames[0].shape[1]))
    for j, fi in enumerate(indices):
        r, c = divmod(j, per_row)
        text = f"#{int(fi)}" if fps is None else f"{int(fi) / fps:.2f}s"
        _label(grid, text, (2 + c * (tw + 2) + 2, 2 + r * (th + 2) + 13), scale=max(0.3, min(0.45, tw / 250)))
    if grid.shape[1] < width:  # integer tile widths leave a few pixels: pad to the figure width
        grid = np.hstack([grid, np.full((grid.shape[0], width - grid.shape[1], 3), 255, np.uint8)])
    head = np.full((22, grid.shape[1], 3), 255, np.uint8)
    cv2.putText(head, title, (6, 16), _FONT, 0.5, color, 1, cv2.LINE_AA)
    return np.vstack([head, grid])


def comparison_figure(
    frames: np.ndarray,
    scores: Sequence[float],
    motion_indices: Sequence[int],
    uniform_indices: Sequence[int],
    motion_reasons: Sequence[str] | None = None,
    fps: float | None = None,
    width: int = 1280,
    title: str | None = None,
) -> np.ndarray:
    """The paper's Fig. 3: the motion-score curve with both selections marked, and the frames
    each selection picked (motion-aware above, uniform below). Returns a BGR image."""
    scores = np.asarray(scores, dtype=np.float64)
    n = len(scores)
    if n < 2:
        raise ValueError("comparison_figure needs at least 2 frames of scores")
    plot_h, left, right, top, bottom = 230, 60, 20, 34, 36
    plot = np.full((plot_h, width, 3), 255, np.uint8)
    x0, x1, y0, y1 = left, width - right, top, plot_h - bottom
    smax = float(scores.max()) or 1.0

    def px(i):
        return int(round(x0 + (x1 - x0) * i / (n - 1)))

    def py(s):
        return int(round(y1 - (y1 - y0) * s / (smax * 1.05)))

    cv2.rectangle(plot, (x0, y0), (x1, y1), (180, 180, 180), 1)
    for frac in (0.25, 0.5, 0.75, 1.0):
        yy = py(frac * smax)
        cv2.line(plot, (x0, yy), (x1, yy), (230, 230, 230), 1)
        cv2.putText(plot, f"{frac * smax:.2f}", (4, yy + 4), _FONT, 0.35, (90, 90, 90), 1, cv2.LINE_AA)
    for fi in uniform_indices:
        cv2.line(plot, (px(fi), y0), (px(fi), y1), (235, 210, 180), 1)
    pts = np.array([[px(i), py(s)] for i, s in enumerate(scores)], np.int32)
    cv2.polylines(plot, [pts], False, (40, 40, 40), 1, cv2.LINE_AA)
    for fi in uniform_indices:
        cv2.drawMarker(plot, (px(fi), y1 + 8), UNIFORM_BGR, cv2.MARKER_TRIANGLE_UP, 9, 2)
    for j, fi in enumerate(motion_indices):
        color = FILL_BGR if motion_reasons is not None and motion_reasons[j] != "motion" else MOTION_BGR
        cv2.circle(plot, (px(fi), py(scores[int(fi)])), 4, color, -1, cv2.LINE_AA)
    # Axis ticks: frames (and seconds with fps).
    for i in np.linspace(0, n - 1, 9).astype(int):
        label = f"{i}" if fps is None else f"{i} ({i / fps:.1f}s)"
        (tw, _), _ = cv2.getTextSize(label, _FONT, 0.33, 1)
        tx = int(np.clip(px(i) - tw // 2, 0, width - tw - 2))
        cv2.putText(plot, label, (tx, plot_h - 6), _FONT, 0.33, (90, 90, 90), 1, cv2.LINE_AA)
    cv2.putText(
        plot,
        title or "motion score sigma_k (mean |flow|, px/frame)",
        (x0, 20),
        _FONT,
        0.5,
        (30, 30, 30),
        1,
        cv2.LINE_AA,
    )
    legend_x = width - 430
    cv2.circle(plot, (legend_x, 16), 4, MOTION_BGR, -1)
    cv2.putText(plot, "motion-aware", (legend_x + 8, 20), _FONT, 0.4, MOTION_BGR, 1, cv2.LINE_AA)
    cv2.circle(plot, (legend_x + 115, 16), 4, FILL_BGR, -1)
    cv2.putText(plot, "gap fill", (legend_x + 123, 20), _FONT, 0.4, FILL_BGR, 1, cv2.LINE_AA)
    cv2.drawMarker(plot, (legend_x + 200, 16), UNIFORM_BGR, cv2.MARKER_TRIANGLE_UP, 9, 2)
    cv2.putText(plot, "uniform", (legend_x + 208, 20), _FONT, 0.4, UNIFORM_BGR, 1, cv2.LINE_AA)
    top_row = _thumb_row(
        frames,
        motion_indices,
        motion_reasons,
        width,
        MOTION_BGR,
        f"motion-aware selection (K={len(motion_indices)})",
        fps,
    )
    bottom_row = _thumb_row(
        frames, uniform_indices, None, width, UNIFORM_BGR, f"uniform sampling (K={len(uniform_indices)})", fps
    )
    return np.vstack([plot, top_row, bottom_row])


def save_png(path: str | os.PathLike, image: np.ndarray) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    if not cv2.imwrite(str(p), image):
        raise OSError(f"could not write {p}")
    return p
