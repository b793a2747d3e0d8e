"""Make a clean rendered clip look more like footage people film: test material for the analysis.

`degrade(src, dst)` rewrites a clip with the hazards of real videos, each switchable: a slow
zoom and hand-held shake, motion blur, a shiny floor that mirrors the subject, a post that
sweeps past in front of it, a text overlay, and strong JPEG compression. Deterministic per seed.
A rider on the subject's back (a person on a horse, a payload on a robot) needs to know where
the back is: it is drawn from a render's ground truth (the keypoints in `<clip>.json`).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

import cv2
import numpy as np
from scipy import ndimage

from maroesl_jax.video import io as vio


@dataclasses.dataclass(frozen=True)
class Hazards:
    zoom: float = 0.12  # peak extra scale of a slow zoom in and out
    shake_px: float = 2.0  # hand-held jitter (std, px at 320 wide)
    shake_smooth: float = 0.0  # frames of Gaussian smoothing of the jitter: 0 is white (a jolt every
    # frame), ~5 at 30 fps a hand's sway of a few Hz
    blur_px: int = 5  # horizontal motion-blur kernel length
    reflection: float = 0.3  # mirrored floor's strength (0: none)
    floor_share: float = 0.28  # lower share of the frame that mirrors what is above it
    occluder: bool = True  # a dark post crossing the frame in front of the subject
    overlay: str = "REC"  # static text in a corner ("" for none)
    jpeg_quality: int = 40  # re-encoding quality (100: none)
    rider: bool = False  # a rider on the back, swaying behind the trunk's motion (needs keypoints)
    seed: int = 0


def _shake_path(n: int, hz: Hazards, rng: np.random.Generator) -> np.ndarray:
    """[n, 2] camera offsets (px at 320 wide) with std shake_px, white or smoothed."""
    jitter = rng.normal(0.0, 1.0, (n, 2))
    if hz.shake_smooth > 0:
        jitter = ndimage.gaussian_filter1d(jitter, hz.shake_smooth, axis=0, mode="reflect")
        jitter /= max(float(jitter.std()), 1e-9)
    return hz.shake_px * jitter


def _zoom_shake(frame: np.ndarray, k: int, n: int, hz: Hazards, offset: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    scale = 1.0 + hz.zoom * 0.5 * (1 - np.cos(2 * np.pi * k / max(n, 1)))
    dx, dy = offset * w / 320
    m = cv2.getRotationMatrix2D((w / 2, h / 2), 0.0, scale)
    m[:, 2] += (dx, dy)
    return cv2.warpAffine(frame, m, (w, h), borderMode=cv2.BORDER_REFLECT)


def _reflect(frame: np.ndarray, hz: Hazards) -> np.ndarray:
    h = frame.shape[0]
    rows = int(round(hz.floor_share * h))
    top = h - rows
    mirrored = frame[top - rows : top][::-1].astype(np.float32)
    out = frame.astype(np.float32)
    out[top:] = (1 - hz.reflection) * out[top:] + hz.reflection * mirrored
    return np.clip(out, 0, 255).astype(np.uint8)


def _occlude(frame: np.ndarray, k: int, n: int) -> np.ndarray:
    h, w = frame.shape[:2]
    x = int(round((0.2 + 0.6 * k / max(n - 1, 1)) * w))
    out = frame.copy()
    cv2.rectangle(out, (x, 0), (x + max(3, w // 40), h), (40, 38, 35), -1)
    return out


RIDER_LAG = 3  # frames a rider's upper body trails the trunk (it is carried, not driven)


def _px(p) -> tuple[int, int]:
    return int(round(float(p[0]))), int(round(float(p[1])))


def _draw_rider(frame: np.ndarray, k: int, keypoints: dict[str, np.ndarray]) -> np.ndarray:
    """A seated figure on the back at frame k: torso, head and a leg down the near flank, scaled to
    the body's length in the picture; the seat moves with the trunk, the upper body RIDER_LAG
    frames behind it."""
    front = 0.5 * (keypoints["FL_hip"] + keypoints["FR_hip"])
    rear = 0.5 * (keypoints["RL_hip"] + keypoints["RR_hip"])
    back = 0.5 * (front + rear)
    seat = back[k]
    length = float(np.linalg.norm(front[k] - rear[k])) or 1.0
    shoulders = back[max(0, k - RIDER_LAG)] + np.array([0.0, -0.55 * length])
    knee = seat + np.array([0.12, 0.12]) * length
    foot = knee + np.array([-0.04, 0.22]) * length
    torso, limb = max(2, int(round(0.16 * length))), max(2, int(round(0.08 * length)))
    out = frame.copy()
    cv2.line(out, _px(seat - [0, 0.06 * length]), _px(shoulders), (40, 60, 150), torso, cv2.LINE_AA)
    cv2.circle(out, _px(shoulders - [0, 0.13 * length]), limb, (90, 120, 170), -1)
    cv2.line(out, _px(seat), _px(knee), (60, 50, 40), limb, cv2.LINE_AA)
    cv2.line(out, _px(knee), _px(foot), (60, 50, 40), limb, cv2.LINE_AA)
    return out


def degrade_frames(frames, hz: Hazards = Hazards(), keypoints: dict | None = None) -> list[np.ndarray]:
    """The hazards applied to BGR uint8 frames (see Hazards). keypoints: {name: [T, 2]} pixels of
    the render's hips ("FL_hip", ...), for the rider."""
    if hz.rider and not keypoints:
        raise ValueError("Hazards.rider needs the render's keypoints (degrade reads them from <clip>.json)")
    rng = np.random.default_rng(hz.seed)
    n = len(frames)
    path = _shake_path(n, hz, rng)
    kernel = np.full((1, max(1, hz.blur_px)), 1.0 / max(1, hz.blur_px), np.float32)
    kp = {name: np.asarray(v, np.float64) for name, v in (keypoints or {}).items()}
    out = []
    for k, f in enumerate(frames):
        f = _draw_rider(f, k, kp) if hz.rider else f
        g = _zoom_shake(f, k, n, hz, path[k]) if (hz.zoom or hz.shake_px) else f
        if hz.blur_px > 1:
            g = cv2.filter2D(g, -1, kernel)
        if hz.reflection > 0:
            g = _reflect(g, hz)
        if hz.occluder:
            g = _occlude(g, k, n)
        if hz.overlay:
            cv2.putText(g, hz.overlay, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (30, 30, 230), 1, cv2.LINE_AA)
        if hz.jpeg_quality < 100:
            ok, buf = cv2.imencode(".jpg", g, [cv2.IMWRITE_JPEG_QUALITY, hz.jpeg_quality])
            g = cv2.imdecode(buf, cv2.IMREAD_COLOR) if ok else g
        out.append(g)
    return out


def degrade(src: str | os.PathLike, dst: str | os.PathLike, hz: Hazards = Hazards()) -> Path:
    """Rewrite the clip `src` as `dst` with the hazards (same frame rate, same size)."""
    clip = vio.read_video(src, max_side=4096, keep_repeats=True)
    keypoints = None
    if hz.rider:
        truth = Path(src).with_suffix(".json")
        if not truth.exists():
            raise FileNotFoundError(f"a rider is drawn from the render's keypoints: expected {truth}")
        keypoints = json.loads(truth.read_text())["keypoints_px"]
    return vio.write_video(dst, degrade_frames(list(clip.frames), hz, keypoints), clip.fps)
