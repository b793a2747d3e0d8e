"""Evaluation figures in the style of the MA-ROESL paper, drawn with OpenCV (no matplotlib).

- Fig. 4: contact patterns: `plot_contact_pattern` (from maroesl_jax.rewards.plots).
- Fig. 5: DTW per skill as a bar chart: `plot_dtw_bars` (one bar per skill, or grouped bars
  per method).
- Fig. 6: thigh joint positions of all four legs over a 300-step stable window:
  `plot_thigh_joints` with `stable_window`.
`write_rollout_figures` draws Figs. 4 and 6 for one rollout into a folder.
Every function returns the BGR image and writes a PNG when given a path.
"""

from __future__ import annotations

import math
import os

import cv2
import numpy as np

from maroesl_jax.env import constants as c
from maroesl_jax.gait import FEET
from maroesl_jax.rewards.plots import plot_contact_pattern

__all__ = [
    "plot_contact_pattern",
    "plot_dtw_bars",
    "plot_thigh_joints",
    "stable_window",
    "write_rollout_figures",
]

TEXT = (40, 40, 40)
GRID = (225, 225, 225)
FONT = cv2.FONT_HERSHEY_SIMPLEX
THIGH_INDEX = tuple(3 * i + 1 for i in range(4))  # thigh joint of FL, FR, RL, RR in the 12 joints
BAR_COLOURS = [(180, 119, 31), (14, 127, 255), (44, 160, 44), (40, 39, 214), (189, 103, 148)]  # BGR


def _leg_bgr(leg: str) -> tuple[int, int, int]:
    r, g, b, _ = c.LEG_RGBA[leg]
    return int(b * 255), int(g * 255), int(r * 255)


def _nice_ticks(lo: float, hi: float, target: int = 6) -> np.ndarray:
    span = max(hi - lo, 1e-9)
    raw = span / target
    base = 10 ** math.floor(math.log10(raw))
    step = next(m * base for m in (1, 2, 2.5, 5, 10) if m * base >= raw)
    return np.arange(math.ceil(lo / step - 1e-9) * step, hi + 1e-9, step)


def _fmt(v: float) -> str:
    s = f"{round(float(v), 10):.4g}"
    return "0" if s in ("-0", "0") else s


def _save(img: np.ndarray, path: str | None, what: str) -> np.ndarray:
    if path is not None:
        os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
        if not cv2.imwrite(path, img):
            raise OSError(f"could not write the {what} to {path} (use a .png path in a writable folder)")
    return img


class _Axes:
    """A plot area with data -> pixel mapping, grid, ticks and labels."""

    def __init__(self, img, box, xlim, ylim):
        self.img, (self.x0, self.y0, self.x1, self.y1) = img, box
        self.xlim, self.ylim = xlim, ylim

    def px(self, x, y):
        (a, b), (lo, hi) = self.xlim, self.ylim
        u = self.x0 + (np.asarray(x) - a) / max(b - a, 1e-12) * (self.x1 - self.x0)
        v = self.y1 - (np.asarray(y) - lo) / max(hi - lo, 1e-12) * (self.y1 - self.y0)
        return u, v

    def frame(self, xlabel: str, ylabel: str, xticks=True):
        img = self.img
        for t in _nice_ticks(*self.ylim):
            _, v = self.px(self.xlim[0], t)
            cv2.line(img, (self.x0, int(v)), (self.x1, int(v)), GRID, 1)
            cv2.putText(
                img, _fmt(t), (self.x0 - 8 - 8 * len(_fmt(t)), int(v) + 4), FONT, 0.4, TEXT, 1, cv2.LINE_AA
            )
        if xticks:
            for t in _nice_ticks(*self.xlim):
                u, _ = self.px(t, self.ylim[0])
                cv2.line(img, (int(u), self.y1), (int(u), self.y1 + 5), TEXT, 1)
                cv2.putText(
                    img, _fmt(t), (int(u) - 4 * len(_fmt(t)), self.y1 + 20), FONT, 0.4, TEXT, 1, cv2.LINE_AA
                )
        cv2.rectangle(img, (self.x0, self.y0), (self.x1, self.y1), TEXT, 1)
        if xlabel:
            cv2.putText(
                img,
                xlabel,
                ((self.x0 + self.x1) // 2 - 4 * len(xlabel), self.y1 + 40),
                FONT,
                0.45,
                TEXT,
                1,
                cv2.LINE_AA,
            )
        if ylabel:
            label = np.full((22, 10 * len(ylabel) + 10, 3), 255, np.uint8)
            cv2.putText(label, ylabel, (4, 16), FONT, 0.45, TEXT, 1, cv2.LINE_AA)
            label = cv2.rotate(label, cv2.ROTATE_90_COUNTERCLOCKWISE)
            h, w = label.shape[:2]
            top = max(0, (self.y0 + self.y1) // 2 - h // 2)
            h = min(h, img.shape[0] - top)
            img[top : top + h, 2 : 2 + w] = label[:h]


# ----------------------------------------------------------------------------- Fig. 6


def stable_window(terminated, length: int = 300, skip: int = 0) -> int:
    """First start index >= skip of a `length`-step window with no episode end in it.

    terminated: [T] bool (falls or resets). Raises ValueError when the rollout has none.
    """
    term = np.asarray(terminated, bool)
    if len(term) - skip < length:
        raise ValueError(
            f"the rollout has {len(term)} steps; a {length}-step window after {skip} warm-up steps "
            "does not fit: run longer or ask for a shorter window"
        )
    ends = np.concatenate([[0], np.cumsum(term)])
    for start in range(skip, len(term) - length + 1):
        if ends[start + length] - ends[start] == 0:
            return start
    raise ValueError(f"no {length}-step window without a fall: the policy never stays up that long")


def plot_thigh_joints(
    joint_pos,
    dt: float,
    path: str | None = None,
    *,
    start: int = 0,
    window: int | None = 300,
    title: str = "Thigh joint positions",
    width: int = 1000,
    height: int = 360,
) -> np.ndarray:
    """Thigh joint angle of FL, FR, RL, RR over time (paper Fig. 6), one colour per leg.

    joint_pos: [T, 12] joint angles (FL, FR, RL, RR x hip, thigh, calf) or [T, 19] qpos.
    start / window: the steps to draw (window None: to the end).
    """
    q = np.asarray(joint_pos, np.float64)
    if q.ndim != 2 or q.shape[1] not in (12, 19):
        raise ValueError(f"joint_pos must be [T, 12] joint angles or [T, 19] qpos, got shape {q.shape}")
    if q.shape[1] == 19:
        q = q[:, 7:]
    stop = len(q) if window is None else start + window
    if start < 0 or stop > len(q) or stop - start < 2:
        raise ValueError(f"window [{start}, {stop}) does not fit a {len(q)}-step sequence")
    q = q[start:stop, list(THIGH_INDEX)]
    t = (start + np.arange(len(q))) * dt
    img = np.full((height, width, 3), 255, np.uint8)
    lo, hi = float(q.min()), float(q.max())
    pad = max(0.05, 0.08 * (hi - lo))
    ax = _Axes(img, (80, 40, width - 130, height - 60), (t[0], t[-1]), (lo - pad, hi + pad))
    ax.frame("time (s)", "thigh angle (rad)")
    for j, leg in enumerate(FEET):
        u, v = ax.px(t, q[:, j])
        pts = np.stack([u, v], 1).round().astype(np.int32)
        cv2.polylines(img, [pts], False, _leg_bgr(leg), 2, cv2.LINE_AA)
        y = 60 + 24 * j
        cv2.line(img, (width - 115, y), (width - 85, y), _leg_bgr(leg), 3)
        cv2.putText(img, leg, (width - 78, y + 5), FONT, 0.5, TEXT, 1, cv2.LINE_AA)
    if title:
        cv2.putText(img, title, (80, 26), FONT, 0.6, TEXT, 1, cv2.LINE_AA)
    return _save(img, path, "thigh-joint plot")


# ----------------------------------------------------------------------------- Fig. 5


def plot_dtw_bars(
    scores: dict,
    path: str | None = None,
    *,
    title: str = "DTW distance per skill (lower is closer)",
    ylabel: str = "DTW distance",
    width: int = 900,
    height: int = 420,
) -> np.ndarray:
    """Bar chart of DTW per skill (paper Fig. 5).

    scores: {skill: value} (one bar each) or {method: {skill: value}} (grouped bars, one
    colour per method, as the paper compares MA-ROESL with baselines). NaN/None: no bar.
    """
    if not scores:
        raise ValueError("scores is empty: pass {skill: dtw} or {method: {skill: dtw}}")
    grouped = all(isinstance(v, dict) for v in scores.values())
    series = scores if grouped else {"": scores}
    skills = list(dict.fromkeys(k for s in series.values() for k in s))
    values = [[s.get(k) for k in skills] for s in series.values()]
    finite = [float(v) for row in values for v in row if v is not None and np.isfinite(v)]
    if not finite:
        raise ValueError("no finite DTW value to draw")
    img = np.full((height, width, 3), 255, np.uint8)
    top = max(finite) * 1.15 if max(finite) > 0 else 1.0
    right = width - (150 if grouped else 30)
    ax = _Axes(img, (80, 44, right, height - 60), (0, len(skills)), (0.0, top))
    ax.frame("", ylabel, xticks=False)
    n_series = len(series)
    group_w = 0.7
    bar_w = group_w / n_series
    for k, skill in enumerate(skills):
        for s, row in enumerate(values):
            v = row[k]
            if v is None or not np.isfinite(v):
                continue
            x_left = k + (1 - group_w) / 2 + s * bar_w
            u0, v0 = ax.px(x_left, 0.0)
            u1, v1 = ax.px(x_left + bar_w * 0.92, float(v))
            colour = BAR_COLOURS[s % len(BAR_COLOURS)]
            cv2.rectangle(img, (int(u0), int(v1)), (int(u1), int(v0)), colour, -1)
            label = f"{v:.3g}"
            cv2.putText(
                img,
                label,
                (int((u0 + u1) / 2) - 4 * len(label), int(v1) - 5),
                FONT,
                0.38,
                TEXT,
                1,
                cv2.LINE_AA,
            )
        u, _ = ax.px(k + 0.5, 0.0)
        cv2.putText(img, skill, (int(u) - 5 * len(skill), height - 36), FONT, 0.5, TEXT, 1, cv2.LINE_AA)
    if grouped:
        for s, name in enumerate(series):
            y = 60 + 24 * s
            cv2.rectangle(
                img, (right + 15, y - 8), (right + 35, y + 6), BAR_COLOURS[s % len(BAR_COLOURS)], -1
            )
            cv2.putText(img, str(name), (right + 42, y + 4), FONT, 0.45, TEXT, 1, cv2.LINE_AA)
    if title:
        cv2.putText(img, title, (80, 28), FONT, 0.6, TEXT, 1, cv2.LINE_AA)
    return _save(img, path, "DTW bar chart")


# ----------------------------------------------------------------------------- per rollout


def write_rollout_figures(
    out_dir: str,
    name: str,
    qpos,
    contacts,
    terminated,
    dt: float,
    *,
    window: int = 300,
    warmup_s: float = 1.0,
) -> dict[str, str]:
    """Contact pattern (Fig. 4) and thigh joints (Fig. 6) of one rollout slot, over the
    first fall-free `window` steps after the warm-up (shorter rollouts: all after it).

    qpos [T, 19], contacts [T, 4], terminated [T]. Returns {figure: path}.
    """
    T = len(qpos)
    skip = min(int(round(warmup_s / dt)), max(T - 2, 0))
    length = min(window, T - skip)
    try:
        start = stable_window(terminated, length, skip)
    except ValueError:
        start = skip
    paths = {
        "contacts": os.path.join(out_dir, f"contacts_{name}.png"),
        "thigh_joints": os.path.join(out_dir, f"thigh_joints_{name}.png"),
    }
    plot_contact_pattern(
        np.asarray(contacts),
        dt,
        paths["contacts"],
        title=f"Contact pattern: {name}",
        start_s=start * dt,
        duration_s=length * dt,
    )
    plot_thigh_joints(
        qpos, dt, paths["thigh_joints"], start=start, window=length, title=f"Thigh joints: {name}"
    )
    return paths
