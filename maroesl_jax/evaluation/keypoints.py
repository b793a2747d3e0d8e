"""2D keypoint tracks of the Go2: exact projections for rollouts, an LK point tracker for videos.

Two ways to get a track, and DTW should only compare tracks made the same way:

* Exact: `project_qpos(model, qpos, camera)` puts a qpos trajectory through a pinhole model
  of a MuJoCo camera and returns the pixel positions of the base, hips, knees and feet
  (`KEYPOINT_NAMES`, the same names and points as the demo clips' ground truth).
  `render_clip(model, qpos, fps)` renders a rollout from a free side camera (static or
  panning, as the demo clips are filmed) and returns the frames with the exact projections.
* Video: `track_subject_points(frames)` follows points on the moving subject with OpenCV:
  a background model gives the subject mask (temporal median of a static camera's frames),
  Shi-Tomasi corners are picked on the subject, the low
  ones (legs) are kept, and each is followed with pyramidal Lucas-Kanade on the masked frames.
  `track_points(frames, points0)` follows given start points (e.g. the feet) the same way.

Plain frame-to-frame LK on thin legs fails twice: the static floor texture inside the window
holds the point back, and small errors add up. Masking the background removes the first; the
second is removed by re-anchoring every frame to the point's appearance in its first frame
(LK from the template frame, started at the frame-to-frame estimate, accepted when it stays
close), so the error does not random-walk. Feet on the far side are hidden by the near legs
whenever the legs cross; their tracks are only as good as what the video shows.
"""

from __future__ import annotations

import dataclasses
import math
import os

import cv2
import numpy as np

from maroesl_jax.gait import FEET

KEYPOINT_NAMES = ("base",) + tuple(f"{leg}_{part}" for leg in FEET for part in ("hip", "knee", "foot"))
FOOT_KEYPOINTS = tuple(f"{leg}_foot" for leg in FEET)


# ----------------------------------------------------------------------------- cameras


@dataclasses.dataclass(frozen=True)
class Pinhole:
    """World -> pixel projection of one camera pose (u right, v down, pixel centres at +0.5)."""

    pos: np.ndarray  # [3]
    forward: np.ndarray  # [3] unit
    up: np.ndarray  # [3] unit
    f: float  # focal length in pixels (square pixels)
    cx: float
    cy: float

    def project(self, points) -> np.ndarray:
        """[..., 3] world points -> [..., 2] pixels."""
        right = np.cross(self.forward, self.up)
        d = np.asarray(points, dtype=np.float64) - self.pos
        depth = d @ self.forward
        return np.stack(
            [self.cx + self.f * (d @ right) / depth, self.cy - self.f * (d @ self.up) / depth], -1
        )


def _focal(fovy_deg: float, height: int) -> float:
    return 0.5 * height / math.tan(math.radians(fovy_deg) / 2.0)


def model_camera(model, data, name: str, size: tuple[int, int]) -> Pinhole:
    """Pinhole of a camera defined in the model (fixed, tracking or trackcom), at `data`'s
    pose (run mj_forward first). size: (width, height) of the image it renders."""
    import mujoco

    cid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
    if cid < 0:
        names = [model.camera(i).name for i in range(model.ncam)]
        raise ValueError(f"the model has no camera {name!r}; cameras: {names}")
    w, h = size
    xmat = np.asarray(data.cam_xmat[cid]).reshape(3, 3)  # columns: camera x (right), y (up), z (back)
    return Pinhole(
        pos=np.array(data.cam_xpos[cid]),
        forward=-xmat[:, 2],
        up=xmat[:, 1],
        f=_focal(float(model.cam_fovy[cid]), h),
        cx=w / 2.0,
        cy=h / 2.0,
    )


def free_camera(
    lookat, distance: float, azimuth_deg: float, elevation_deg: float, fovy_deg: float, size: tuple[int, int]
) -> Pinhole:
    """Pinhole of a MuJoCo free camera (mjvCamera: lookat, distance, azimuth, elevation)."""
    a, e = math.radians(azimuth_deg), math.radians(elevation_deg)
    forward = np.array([math.cos(e) * math.cos(a), math.cos(e) * math.sin(a), math.sin(e)])
    up = np.array([-math.sin(e) * math.cos(a), -math.sin(e) * math.sin(a), math.cos(e)])
    w, h = size
    return Pinhole(
        pos=np.asarray(lookat, dtype=np.float64) - distance * forward,
        forward=forward,
        up=up,
        f=_focal(fovy_deg, h),
        cx=w / 2.0,
        cy=h / 2.0,
    )


# ----------------------------------------------------------------------------- exact tracks


@dataclasses.dataclass(frozen=True)
class KeypointTrack:
    """Pixel positions [T, K, 2] of named keypoints at `fps`, with the image size (w, h)."""

    points: np.ndarray
    names: tuple[str, ...]
    fps: float
    size: tuple[int, int]

    def select(self, names) -> "KeypointTrack":
        idx = [self.names.index(n) for n in names]
        return dataclasses.replace(self, points=self.points[:, idx], names=tuple(names))

    def window(self, start: int, stop: int) -> "KeypointTrack":
        return dataclasses.replace(self, points=self.points[start:stop])

    @classmethod
    def from_ground_truth(cls, truth: dict, names=KEYPOINT_NAMES) -> "KeypointTrack":
        """From a demo clip's ground-truth dict (maroesl_jax.evaluation.demo_clips)."""
        try:
            kp = truth["keypoints_px"]
            pts = np.stack([np.asarray(kp[n], dtype=np.float64) for n in names], axis=1)
        except KeyError as e:
            raise ValueError(
                f"ground truth lacks keypoint {e}; expected keypoints_px with {list(names)}"
            ) from e
        return cls(points=pts, names=tuple(names), fps=float(truth["fps"]), size=tuple(truth["size"]))


def keypoint_sites(model) -> list[tuple[str, str, int]]:
    """(keypoint name, 'body'|'site', id) for KEYPOINT_NAMES: the base body and the
    {leg}_hip_site / {leg}_knee_site / {leg}_foot_site sites of the Go2 model."""
    import mujoco

    out = []
    base = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, "base")
    if base < 0:
        raise ValueError(
            "the model has no body 'base'; keypoints need the Go2 model of maroesl_jax.env.go2_model"
        )
    out.append(("base", "body", base))
    for name in KEYPOINT_NAMES[1:]:
        sid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_SITE, f"{name}_site")
        if sid < 0:
            raise ValueError(
                f"the model has no site {name}_site; keypoints need the Go2 model of "
                "maroesl_jax.env.go2_model"
            )
        out.append((name, "site", sid))
    return out


def keypoint_world(model, data, sources=None) -> np.ndarray:
    """[K, 3] world positions of KEYPOINT_NAMES at `data` (after mj_forward/mj_kinematics)."""
    sources = sources or keypoint_sites(model)
    return np.stack(
        [np.array(data.xpos[i]) if kind == "body" else np.array(data.site_xpos[i]) for _, kind, i in sources]
    )


def project_qpos(
    model, qpos, fps: float, camera: "str | Pinhole" = "side", size: tuple[int, int] = (320, 240)
) -> KeypointTrack:
    """Exact pixel tracks of a qpos trajectory [T, nq] through model camera `camera` (a name)
    or a fixed Pinhole (e.g. clip_camera)."""
    import mujoco

    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must be [T, {model.nq}] for this model, got shape {qpos.shape}")
    data = mujoco.MjData(model)
    sources = keypoint_sites(model)
    out = np.empty((len(qpos), len(sources), 2))
    for t, q in enumerate(qpos):
        data.qpos[:] = q
        mujoco.mj_forward(model, data)
        cam = camera if isinstance(camera, Pinhole) else model_camera(model, data, camera, size)
        out[t] = cam.project(keypoint_world(model, data, sources))
    return KeypointTrack(points=out, names=KEYPOINT_NAMES, fps=float(fps), size=tuple(size))


def clip_camera(truth: dict, base_x) -> Pinhole:
    """A generated clip's recorded camera (its middle frame), moved along x so that a rollout
    with base x positions `base_x` is framed where the clip frames the robot."""
    cams = truth.get("cameras")
    if not cams:
        raise ValueError(
            "clip ground truth has no recorded cameras (regenerate it with `maroesl demo-clips`)"
        )
    cam = cams[len(cams) // 2]
    shift = float(np.mean(base_x) - np.mean(np.asarray(truth["base_pos"])[:, 0]))
    return Pinhole(
        pos=np.asarray(cam["pos"], np.float64) + [shift, 0.0, 0.0],
        forward=np.asarray(cam["forward"]),
        up=np.asarray(cam["up"]),
        f=float(cam["fy"]),
        cx=float(cam["cx"]),
        cy=float(cam["cy"]),
    )


def clip_dtw(
    model, qpos, fps: float, truth: dict, *, camera: str = "clip", features: str = "motion", band: float = 0.1
) -> float:
    """Keypoint DTW between a generated clip's ground truth and a qpos trajectory [T, nq].

    Default: the rollout seen through the clip's own camera, compared on motion features
    (posture, stride amplitude and framing drop out; the gait's timing and bob stay). Only
    this setup told every demo gait from the others on trained policies (benchmarks/RESULTS.md);
    camera="side", features="pose" is the older comparison."""
    from maroesl_jax.evaluation.dtw import keypoint_dtw

    demo = KeypointTrack.from_ground_truth(truth)
    qpos = np.asarray(qpos, dtype=np.float64)
    view = clip_camera(truth, qpos[:, 0]) if camera == "clip" else camera
    track = project_qpos(model, qpos, fps, camera=view, size=tuple(demo.size))
    return float(
        keypoint_dtw(demo.points, demo.fps, track.points, fps, band=band, features=features).distance
    )


# ----------------------------------------------------------------------------- rendering


class RenderUnavailable(RuntimeError):
    """No OpenGL context: set MUJOCO_GL=egl (GPU) or osmesa (CPU) before importing mujoco."""


def _renderer(model, width: int, height: int):
    import mujoco

    if model.vis.global_.offwidth < width or model.vis.global_.offheight < height:
        model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
        model.vis.global_.offheight = max(height, model.vis.global_.offheight)
    try:
        return mujoco.Renderer(model, height=height, width=width)
    except Exception as e:  # no GL context: say how to get one
        raise RenderUnavailable(
            f"cannot create an OpenGL context ({e}); MUJOCO_GL is {os.environ.get('MUJOCO_GL', 'unset')!r}. "
            "Use MUJOCO_GL=egl on a GPU host, or install libosmesa6 and set MUJOCO_GL=osmesa "
            "PYOPENGL_PLATFORM=osmesa, before Python imports mujoco"
        ) from e


@dataclasses.dataclass(frozen=True)
class Clip:
    """A rendered clip: BGR frames [T, H, W, 3] uint8 at fps, with exact keypoint tracks."""

    frames: np.ndarray
    fps: float
    keypoints: KeypointTrack


def render_clip(
    model,
    qpos,
    fps: float,
    *,
    size: tuple[int, int] = (320, 240),
    camera_mode: str = "static",
    distance: float | None = None,
    elevation_deg: float = -6.0,
    height: float = 0.30,
    shadows: bool = False,
) -> Clip:
    """Render a qpos trajectory [T, nq] from a side camera on the -y side looking along +y,
    framed the way the demo clips are (`demo_clips.camera_path`: "static" fits the whole
    path, "pan" turns to follow), and project the keypoints through the same camera."""
    import mujoco

    from maroesl_jax.evaluation.demo_clips import CameraConfig, camera_path

    qpos = np.asarray(qpos, dtype=np.float64)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"qpos must be [T, {model.nq}] for this model, got shape {qpos.shape}")
    width, height_px = size
    t = np.arange(len(qpos)) / fps
    cfg = CameraConfig(mode=camera_mode, distance=distance, elevation_deg=elevation_deg, height=height)
    fovy = float(model.vis.global_.fovy)
    path = camera_path(cfg, qpos[:, 0], t, width / height_px, fovy)
    data = mujoco.MjData(model)
    sources = keypoint_sites(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    frames = np.empty((len(qpos), height_px, width, 3), np.uint8)
    pts = np.empty((len(qpos), len(sources), 2))
    renderer = _renderer(model, width, height_px)
    try:
        for i, q in enumerate(qpos):
            data.qpos[:] = q
            mujoco.mj_forward(model, data)
            cam.lookat[:] = path.lookat[i]
            cam.distance, cam.azimuth, cam.elevation = path.distance[i], path.azimuth[i], path.elevation[i]
            renderer.update_scene(data, camera=cam)
            if not shadows:
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
                renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
            frames[i] = renderer.render()[:, :, ::-1]
            pin = free_camera(
                path.lookat[i], path.distance[i], path.azimuth[i], path.elevation[i], fovy, size
            )
            pts[i] = pin.project(keypoint_world(model, data, sources))
    finally:
        renderer.close()
    return Clip(
        frames=frames, fps=float(fps), keypoints=KeypointTrack(pts, KEYPOINT_NAMES, float(fps), tuple(size))
    )


def reference_qpos(spec, seconds: float, fps: float, phase0: float = 0.0) -> np.ndarray:
    """Kinematic playback of a GaitSpec's reference gait as qpos [T, 19] (no dynamics): the
    stand-in for a rollout where no trained policy exists yet."""
    from maroesl_jax.env.reference_motion import reference_motion

    t = np.arange(int(round(seconds * fps))) / fps + phase0 / spec.stride_hz
    motion = reference_motion(spec, t, x0=-0.5 * spec.forward_speed * seconds)
    return np.concatenate([motion.base_pos, motion.base_quat, motion.joint_angles], axis=1)


# ----------------------------------------------------------------------------- video tracker


@dataclasses.dataclass(frozen=True)
class TrackerConfig:
    """Settings of the subject mask and the LK tracker (defaults suit ~320x240 side views).

    diff_threshold: a pixel belongs to the subject when a colour channel differs from the
      background (temporal median of `background_frames` frames; static camera) by more than
      this (0..255). max_subject_fraction: a larger typical subject area means a moving camera.
    win / levels: LK window and pyramid levels for the frame-to-frame step (a swinging foot
      moves up to ~10 px per frame at 30 fps). anchor_win / anchor_levels / anchor_max_px:
      the re-anchoring step against the point's first appearance.
    max_points, quality, min_distance: Shi-Tomasi selection on the subject.
    low_fraction: keep points below this fraction of the subject's height (0 = top of the
      subject, 1 = its lowest pixel): the legs, not the trunk.
    reseed_every: frames between new selections (lost points are replaced).
    """

    diff_threshold: float = 25.0
    max_subject_fraction: float = 0.35
    win: int = 13
    levels: int = 3
    anchor_win: int = 11
    anchor_levels: int = 1
    anchor_max_px: float = 5.0
    max_points: int = 60
    quality: float = 0.02
    min_distance: int = 4
    low_fraction: float = 0.4
    reseed_every: int = 10
    background_frames: int = 90

    def __post_init__(self):
        if self.win < 3 or self.anchor_win < 3:
            raise ValueError("LK windows must be at least 3 pixels")


_LK_CRITERIA = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)


def _check_frames(frames) -> np.ndarray:
    f = np.asarray(frames)
    if f.ndim != 4 or f.shape[-1] != 3 or f.dtype != np.uint8 or len(f) < 2:
        raise ValueError(f"frames must be [T >= 2, H, W, 3] uint8 BGR, got shape {f.shape} dtype {f.dtype}")
    return f


def _gray(frames: np.ndarray) -> np.ndarray:
    return np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames])


class MovingCameraError(ValueError):
    """The clip's background is not static, so the median background model does not apply."""


def background_model(frames: np.ndarray, cfg: "TrackerConfig | None" = None) -> np.ndarray:
    """[H, W, 3] float32 background: the temporal median of up to `background_frames` frames.

    Needs a static camera and a subject that moves across the view (a side view of a walking
    robot does). A panning or travelling camera is detected by `subject_masks` (most of the
    image then differs from the median) and refused with a MovingCameraError.
    """
    cfg = cfg or TrackerConfig()
    frames = _check_frames(frames)
    pick = np.unique(
        np.linspace(0, len(frames) - 1, min(len(frames), cfg.background_frames)).round().astype(int)
    )
    return np.median(frames[pick], axis=0).astype(np.float32)


def subject_masks(frames, cfg: TrackerConfig = TrackerConfig(), background=None) -> np.ndarray:
    """[T, H, W] uint8 masks (1 = subject) from the difference to the background model.

    Raises MovingCameraError when the subject would cover more than `max_subject_fraction`
    of the image in most frames: then the camera moves and the background is not static.
    """
    frames = _check_frames(frames)
    bg = background_model(frames, cfg) if background is None else np.asarray(background, np.float32)
    open_k, dil_k = np.ones((2, 2), np.uint8), np.ones((3, 3), np.uint8)
    masks = np.empty(frames.shape[:3], np.uint8)
    for t, f in enumerate(frames):
        d = np.abs(f.astype(np.float32) - bg).max(axis=-1) > cfg.diff_threshold
        masks[t] = cv2.dilate(cv2.morphologyEx(d.astype(np.uint8), cv2.MORPH_OPEN, open_k), dil_k)
    covered = float(np.median(masks.mean(axis=(1, 2))))
    if covered > cfg.max_subject_fraction:
        raise MovingCameraError(
            f"{covered:.0%} of the image differs from the median background in a typical frame: the camera "
            "seems to move (pan or travel). The LK tracker needs a static side view; trim the clip to a "
            "static-camera part, or compare exact keypoint projections instead"
        )
    return masks


def masked_frames(frames, masks) -> np.ndarray:
    """Frames with the background blacked out: what LK tracks (no floor texture to stick to)."""
    return (np.asarray(frames) * np.asarray(masks)[..., None]).astype(np.uint8)


def _lk(prev, cur, pts, win, levels, guess=None):
    flags = 0 if guess is None else cv2.OPTFLOW_USE_INITIAL_FLOW
    nxt, st, err = cv2.calcOpticalFlowPyrLK(
        prev,
        cur,
        pts.reshape(-1, 1, 2).astype(np.float32),
        None if guess is None else guess.reshape(-1, 1, 2).astype(np.float32).copy(),
        winSize=(win, win),
        maxLevel=levels,
        criteria=_LK_CRITERIA,
        flags=flags,
    )
    return nxt.reshape(-1, 2).astype(np.float64), st.ravel() == 1


class _AnchoredTracker:
    """Frame-to-frame pyramidal LK plus re-anchoring on each point's template frame."""

    def __init__(self, images: np.ndarray, cfg: TrackerConfig):
        self.images, self.cfg = images, cfg
        h, w = images.shape[1:3]
        self.size = (w, h)

    def step(self, t: int, pts: np.ndarray, tmpl_frame: np.ndarray, tmpl_pos: np.ndarray):
        """Points at frame t-1 -> (points at frame t, alive)."""
        cfg = self.cfg
        nxt, ok = _lk(self.images[t - 1], self.images[t], pts, cfg.win, cfg.levels)
        for f in np.unique(tmpl_frame):
            sel = np.flatnonzero((tmpl_frame == f) & ok)
            if len(sel) == 0 or f == t:
                continue
            refined, ok2 = _lk(
                self.images[f],
                self.images[t],
                tmpl_pos[sel],
                cfg.anchor_win,
                cfg.anchor_levels,
                guess=nxt[sel],
            )
            close = ok2 & (np.linalg.norm(refined - nxt[sel], axis=1) < cfg.anchor_max_px)
            nxt[sel[close]] = refined[close]
        w, h = self.size
        inside = (nxt[:, 0] >= 0) & (nxt[:, 0] < w) & (nxt[:, 1] >= 0) & (nxt[:, 1] < h)
        return nxt, ok & inside


def track_points(frames, points0, cfg: TrackerConfig = TrackerConfig(), masks=None) -> np.ndarray:
    """Follow given start points [N, 2] (pixels in frame 0) through frames [T, H, W, 3] BGR.

    Returns [T, N, 2]; a point LK loses (or that leaves the image) is NaN from then on.
    """
    frames = _check_frames(frames)
    p0 = np.asarray(points0, dtype=np.float64).reshape(-1, 2)
    masks = subject_masks(frames, cfg) if masks is None else masks
    tracker = _AnchoredTracker(masked_frames(frames, masks), cfg)
    out = np.full((len(frames), len(p0), 2), np.nan)
    out[0] = p0
    alive = np.ones(len(p0), bool)
    pts = p0.copy()
    tmpl_frame, tmpl_pos = np.zeros(len(p0), int), p0.copy()
    for t in range(1, len(frames)):
        nxt, ok = tracker.step(t, pts, tmpl_frame, tmpl_pos)
        alive &= ok
        pts = np.where(alive[:, None], nxt, pts)
        out[t, alive] = pts[alive]
    return out


@dataclasses.dataclass(frozen=True)
class PointTracks:
    """Tracks of automatically selected subject points: points [T, N, 2] (NaN where a track
    does not exist), boxes [T, 4] subject box (x0, y0, x1, y1) per frame (NaN if none), fps."""

    points: np.ndarray
    boxes: np.ndarray
    fps: float

    @property
    def n_tracks(self) -> int:
        return int(self.points.shape[1])

    def coverage(self) -> np.ndarray:
        """[T] tracked points per frame."""
        return np.isfinite(self.points[..., 0]).sum(axis=1)


def subject_box(mask: np.ndarray) -> np.ndarray:
    """(x0, y0, x1, y1) of a subject mask from robust percentiles (NaN when empty)."""
    ys, xs = np.nonzero(mask)
    if len(xs) < 10:
        return np.full(4, np.nan)
    return np.array(
        [np.percentile(xs, 1), np.percentile(ys, 1), np.percentile(xs, 99), np.percentile(ys, 99)]
    )


def _low_mask(mask: np.ndarray, box: np.ndarray, low_fraction: float) -> np.ndarray:
    out = mask.copy()
    if np.all(np.isfinite(box)):
        y_cut = int(box[1] + low_fraction * (box[3] - box[1]))
        out[: max(y_cut, 0)] = 0
    return out


def track_subject_points(frames, fps: float, cfg: TrackerConfig = TrackerConfig()) -> PointTracks:
    """Shi-Tomasi points on the lower part of the moving subject (the legs), followed with
    anchored pyramidal LK; lost points are replaced every `reseed_every` frames."""
    frames = _check_frames(frames)
    masks = subject_masks(frames, cfg)
    images = masked_frames(frames, masks)
    gray = _gray(images)
    tracker = _AnchoredTracker(images, cfg)
    boxes = np.stack([subject_box(m) for m in masks])
    n = len(frames)
    columns: list[np.ndarray] = []  # one [T, 2] array per track
    live_idx: list[int] = []
    pts = np.zeros((0, 2))
    tmpl_frame, tmpl_pos = np.zeros(0, int), np.zeros((0, 2))

    def seed(t: int):
        nonlocal pts, tmpl_frame, tmpl_pos
        want = cfg.max_points - len(live_idx)
        if want <= 0:
            return
        sel_mask = _low_mask(masks[t], boxes[t], cfg.low_fraction)
        for p in pts:  # keep new points away from live ones
            cv2.circle(sel_mask, (int(round(p[0])), int(round(p[1]))), cfg.min_distance, 0, -1)
        found = cv2.goodFeaturesToTrack(gray[t], want, cfg.quality, cfg.min_distance, mask=sel_mask)
        if found is None:
            return
        found = found.reshape(-1, 2).astype(np.float64)
        for p in found:
            col = np.full((n, 2), np.nan)
            col[t] = p
            columns.append(col)
            live_idx.append(len(columns) - 1)
        pts = np.concatenate([pts, found])
        tmpl_frame = np.concatenate([tmpl_frame, np.full(len(found), t)])
        tmpl_pos = np.concatenate([tmpl_pos, found])

    seed(0)
    for t in range(1, n):
        if len(live_idx):
            nxt, ok = tracker.step(t, pts, tmpl_frame, tmpl_pos)
            # A point that drifts off the subject is lost (it would follow the background).
            xi = np.clip(np.round(nxt[:, 0]).astype(int), 0, masks.shape[2] - 1)
            yi = np.clip(np.round(nxt[:, 1]).astype(int), 0, masks.shape[1] - 1)
            ok &= masks[t][yi, xi] > 0
            for k in np.flatnonzero(ok):
                columns[live_idx[k]][t] = nxt[k]
            keep = np.flatnonzero(ok)
            live_idx = [live_idx[k] for k in keep]
            pts, tmpl_frame, tmpl_pos = nxt[keep], tmpl_frame[keep], tmpl_pos[keep]
        if t % cfg.reseed_every == 0:
            seed(t)
    points = np.stack(columns, axis=1) if columns else np.full((n, 0, 2), np.nan)
    return PointTracks(points=points, boxes=boxes, fps=float(fps))
