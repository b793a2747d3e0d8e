"""Render Go2 trajectories with mujoco.Renderer (CPU MuJoCo; MJX states are copied over).

Set MUJOCO_GL=egl on a GPU host and MUJOCO_GL=osmesa (with PYOPENGL_PLATFORM=osmesa and
the libosmesa6 package) on a CPU-only host, before mujoco is imported.
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np

from maroesl_jax.env.go2_model import load_mj_model


class RenderError(RuntimeError):
    pass


def render_qpos(
    qpos: np.ndarray,
    *,
    width: int = 320,
    height: int = 240,
    camera: str = "side",
    mj_model: mujoco.MjModel | None = None,
) -> np.ndarray:
    """Frames [T, H, W, 3] uint8 for a qpos trajectory [T, nq] of one env (kinematic replay)."""
    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2:
        raise ValueError(f"qpos must be [T, nq], got shape {qpos.shape}")
    m = mj_model if mj_model is not None else load_mj_model("full")
    if qpos.shape[1] != m.nq:
        raise ValueError(f"qpos has {qpos.shape[1]} columns but the model has nq={m.nq}")
    d = mujoco.MjData(m)
    try:
        renderer = mujoco.Renderer(m, height=height, width=width)
    except Exception as e:  # no GL context: say how to get one
        raise RenderError(
            f"could not create an OpenGL context for rendering ({e}). MUJOCO_GL is "
            f"{os.environ.get('MUJOCO_GL', 'unset')!r}: use MUJOCO_GL=egl on a GPU host, or install "
            f"libosmesa6 and set MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa on a CPU host"
        ) from e
    frames = np.empty((len(qpos), height, width, 3), dtype=np.uint8)
    try:
        for t, q in enumerate(qpos):
            d.qpos[:] = q
            mujoco.mj_forward(m, d)
            renderer.update_scene(d, camera=camera)
            frames[t] = renderer.render()
    finally:
        renderer.close()
    return frames


def write_mp4(frames: np.ndarray, path: str | Path, fps: float) -> Path:
    """Write RGB frames [T, H, W, 3] to an MP4 (OpenCV, mp4v codec)."""
    import cv2

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.stem + ".partial" + path.suffix)
    h, w = frames.shape[1:3]
    writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), (w, h))
    if not writer.isOpened():
        raise RenderError(f"OpenCV could not open a video writer for {path}")
    try:
        for f in frames:
            writer.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    finally:
        writer.release()
    os.replace(tmp, path)  # a half-written video never looks finished
    return path


def render_rollout(qpos: np.ndarray, path: str | Path, fps: float = 50.0, **kwargs) -> Path:
    return write_mp4(render_qpos(qpos, **kwargs), path, fps)
