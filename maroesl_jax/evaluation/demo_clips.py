"""Synthetic demo clips with known ground truth: a Go2 playing a kinematic reference gait.

The motion is env.reference_motion's (foot clocks, base motion, leg IK). This module adds:
1. `camera_path(...)`: a side camera looking along +y (the robot walks along +x, left to
   right in the image), static or panning, with its pinhole projection.
2. `render_demo_clip(...)`: sets qpos kinematically, calls mj_forward (no dynamics), renders
   with mujoco.Renderer, composites the backdrop, adds noise, writes the video and returns
   the ground truth (also written as JSON next to the clip).

The clips test the video analysis and give keypoint DTW its ground truth; `maroesl demo-clips`
writes them. Rendering needs headless OpenGL: MUJOCO_GL=egl or osmesa, set before mujoco is
imported.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from pathlib import Path
from typing import Sequence

if not os.environ.get("DISPLAY"):
    # Headless machines: choose a software/EGL context before mujoco picks GLFW. Has no effect
    # when mujoco was already imported; `_make_renderer` then explains what to set.
    os.environ.setdefault("MUJOCO_GL", "egl")

import cv2
import numpy as np

from maroesl_jax.env import constants as go2
from maroesl_jax.env.reference_motion import BodyMotionConfig, reference_motion
from maroesl_jax.gait import FEET, GaitSpec

DEMO_GAITS = ("trot", "pace", "bound", "pronk")
# Whole-body length of the Go2 seen from the side (tail of the trunk box to the nose), m.
BODY_LENGTH_M = 0.1881 + 0.335 + 0.03  # = analysis.GO2_BODY_LENGTH_M


# ----------------------------------------------------------------------------- camera


@dataclasses.dataclass(frozen=True)
class CameraConfig:
    """Side camera on the -y side, looking along +y (the robot walks along +x: left to right).

    mode: "static" (fixed, frames the whole path), "pan" (fixed position, rotates to follow
    the robot with a lag and a slow sway: the background sweeps across the image, as in
    hand-held or tripod-panned footage), or "track" (translates with the robot, like a dolly
    shot: background parallax, which a global-motion model removes only partly).
    azimuth_deg: where a "track" camera looks from (MuJoCo's free-camera azimuth), 90 = from the
    robot's right side (-y); above 90 the camera moves ahead of the robot (a three-quarter view of
    its front), below 90 behind it (of its rear, as simulator tracking cameras often show).
    """

    mode: str = "static"
    distance: float | None = None  # m; None: fit the path (static), 2.0 m (pan), 1.7 m (track)
    height: float = 0.30  # lookat height, m
    elevation_deg: float = -6.0
    follow: float = 0.85  # fraction of the robot's advance the pan/track follows
    sway_m: float = 0.08  # sway of the followed point, m
    sway_hz: float = 0.35
    azimuth_deg: float = 90.0

    def __post_init__(self):
        if self.mode not in ("static", "pan", "track"):
            raise ValueError(f"CameraConfig.mode must be 'static', 'pan' or 'track', got {self.mode!r}")
        if self.azimuth_deg != 90.0 and self.mode != "track":
            raise ValueError("CameraConfig.azimuth_deg other than 90 needs mode='track'")


@dataclasses.dataclass(frozen=True)
class CameraPath:
    """Per-frame free-camera parameters (mujoco.MjvCamera): lookat [T, 3], distance,
    azimuth and elevation [T] (degrees)."""

    lookat: np.ndarray
    distance: np.ndarray
    azimuth: np.ndarray
    elevation: np.ndarray


def camera_path(
    cfg: CameraConfig, base_x: np.ndarray, t: np.ndarray, aspect: float, fovy_deg: float
) -> CameraPath:
    """Where the camera is and looks at each frame of a clip."""
    n = len(t)
    path_mid = 0.5 * (base_x[0] + base_x[-1]) + 0.05
    el = np.full(n, cfg.elevation_deg)
    if cfg.mode == "static":
        span = abs(base_x[-1] - base_x[0]) + BODY_LENGTH_M + 0.9
        half_w = math.tan(math.radians(fovy_deg) / 2) * aspect
        distance = cfg.distance or max(1.4, span / (2 * half_w))
        lookat = np.stack([np.full(n, path_mid), np.zeros(n), np.full(n, cfg.height)], -1)
        return CameraPath(lookat, np.full(n, distance), np.full(n, 90.0), el)
    target_x = path_mid + cfg.follow * (base_x - path_mid) + cfg.sway_m * np.sin(2 * np.pi * cfg.sway_hz * t)
    target = np.stack([target_x, np.zeros(n), np.full(n, cfg.height)], -1)
    if cfg.mode == "track":
        return CameraPath(target, np.full(n, cfg.distance or 1.7), np.full(n, cfg.azimuth_deg), el)
    distance = cfg.distance or 2.0
    e = math.radians(cfg.elevation_deg)
    eye = np.array([path_mid, -distance * math.cos(e), cfg.height - distance * math.sin(e)])
    d = target - eye
    dist = np.linalg.norm(d, axis=1)
    az = np.degrees(np.arctan2(d[:, 1], d[:, 0]))
    elev = np.degrees(np.arcsin(d[:, 2] / dist))
    return CameraPath(target, dist, az, elev)


@dataclasses.dataclass(frozen=True)
class PinholeCamera:
    """World->pixel projection of one rendered frame (from mujoco's mjvGLCamera)."""

    pos: np.ndarray  # [3]
    forward: np.ndarray  # [3] unit
    up: np.ndarray  # [3] unit
    fx: float
    fy: float
    cx: float
    cy: float

    def project(self, points: np.ndarray) -> np.ndarray:
        """[..., 3] world points -> [..., 2] pixel (u right, v down)."""
        right = np.cross(self.forward, self.up)
        d = np.asarray(points) - self.pos
        depth = d @ self.forward
        u = self.cx + self.fx * (d @ right) / depth
        v = self.cy - self.fy * (d @ self.up) / depth
        return np.stack([u, v], axis=-1)

    def to_dict(self) -> dict:
        return dict(
            pos=self.pos.tolist(),
            forward=self.forward.tolist(),
            up=self.up.tolist(),
            fx=self.fx,
            fy=self.fy,
            cx=self.cx,
            cy=self.cy,
        )


def _gl_pinhole(scene, width: int, height: int) -> PinholeCamera:
    """Mono pinhole camera from the scene's two eye cameras (their mean; no stereo is used)."""
    cams = [scene.camera[0], scene.camera[1]]
    pos = np.mean([np.array(c.pos) for c in cams], axis=0)
    fwd = np.mean([np.array(c.forward) for c in cams], axis=0)
    up = np.mean([np.array(c.up) for c in cams], axis=0)
    fwd, up = fwd / np.linalg.norm(fwd), up / np.linalg.norm(up)
    c0 = cams[0]
    half_h = (c0.frustum_top - c0.frustum_bottom) / 2.0
    fy = (height / 2.0) * c0.frustum_near / half_h
    cy = height / 2.0 + fy * (c0.frustum_top + c0.frustum_bottom) / 2.0 / c0.frustum_near
    cx = width / 2.0 - fy * c0.frustum_center / c0.frustum_near
    return PinholeCamera(pos=pos, forward=fwd, up=up, fx=fy, fy=fy, cx=cx, cy=cy)


# ----------------------------------------------------------------------------- backdrop


@dataclasses.dataclass(frozen=True)
class Backdrop:
    """What is seen behind the robot.

    sky: "model" (the model's skybox), an (r, g, b) colour in [0, 1], or "texture" (a seeded
    procedural pattern on a wall `wall_distance` m behind the robot, which scrolls with pans).
    floor_rgb: None (the model's floor) or an (r, g, b) tint of the floor material.
    """

    sky: str | tuple[float, float, float] = "texture"
    floor_rgb: tuple[float, float, float] | None = None
    wall_distance: float = 2.5  # y of the wall (the robot walks along y = 0)
    texture_seed: int = 0

    def __post_init__(self):
        if isinstance(self.sky, str) and self.sky not in ("model", "texture"):
            raise ValueError(
                f"Backdrop.sky must be 'model', 'texture' or an (r, g, b) tuple, got {self.sky!r}"
            )


WALL_PX_PER_M = 120.0


def _wall_texture(seed: int, height: int = 600, width: int = 2400) -> np.ndarray:
    """A muted multi-scale blob pattern (BGR uint8) that optical flow can lock onto.

    It tiles a wall of width / WALL_PX_PER_M metres (wrapping), seen through `_wall_view`.
    """
    rng = np.random.default_rng(seed)
    img = np.zeros((height, width, 3), np.float32)
    for scale, weight in ((60, 0.5), (20, 0.3), (6, 0.2)):
        small = rng.random((max(2, height // scale), max(2, width // scale), 3)).astype(np.float32)
        small = 0.7 * small + 0.3 * small.mean(axis=2, keepdims=True)  # desaturate
        img += weight * cv2.resize(small, (width, height), interpolation=cv2.INTER_CUBIC)
    base = np.array([0.70, 0.66, 0.60], np.float32)
    img = base + 0.5 * (img - img.mean())
    return (np.clip(img, 0, 1) * 255).astype(np.uint8)


def _wall_view(
    texture: np.ndarray, pin: "PinholeCamera", width: int, height: int, wall_y: float
) -> np.ndarray:
    """The textured wall y = wall_y as this camera sees it (exact ray-plane intersection), so a
    pan, a dolly or a tilt moves the backdrop with the right perspective."""
    u, v = np.meshgrid(np.arange(width) + 0.5, np.arange(height) + 0.5)
    right = np.cross(pin.forward, pin.up)
    rays = (
        pin.forward[None, None]
        + ((u - pin.cx) / pin.fx)[..., None] * right
        - ((v - pin.cy) / pin.fy)[..., None] * pin.up
    )
    s = (wall_y - pin.pos[1]) / np.maximum(rays[..., 1], 1e-6)
    hit_x = pin.pos[0] + s * rays[..., 0]
    hit_z = pin.pos[2] + s * rays[..., 2]
    th, tw = texture.shape[:2]
    # Offset so the texture's wrap seam sits far from the stage around x = 0.
    map_x = np.mod((hit_x + 0.5 * tw / WALL_PX_PER_M) * WALL_PX_PER_M, tw).astype(np.float32)
    map_y = np.mod(th - hit_z * WALL_PX_PER_M, th).astype(np.float32)
    return cv2.remap(texture, map_x, map_y, cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP)


# ----------------------------------------------------------------------------- rendering


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    size: tuple[int, int] = (320, 240)  # (width, height)
    fps: float = 30.0
    seconds: float = 5.0
    noise_std: float = 2.0  # Gaussian pixel noise, in 0..255 units
    shadows: bool = False  # shadows/reflections quadruple the CPU render time
    codec: str = "mp4v"


def _make_renderer(model, height: int, width: int):
    import mujoco
    from mujoco.rendering.classic import gl_context

    gl_cls = getattr(gl_context, "GLContext", None)
    if gl_cls is not None and "glfw" in gl_cls.__module__ and not os.environ.get("DISPLAY"):
        raise RuntimeError(
            "cannot render the demo clips: mujoco was imported with the GLFW backend and there is "
            "no display. Set MUJOCO_GL=egl (or MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa) in the "
            "environment before starting Python."
        )
    if model.vis.global_.offwidth < width or model.vis.global_.offheight < height:
        model.vis.global_.offwidth = max(width, model.vis.global_.offwidth)
        model.vis.global_.offheight = max(height, model.vis.global_.offheight)
    try:
        return mujoco.Renderer(model, height, width)
    except Exception as e:  # no usable GL context: say how to get one
        raise RuntimeError(
            f"cannot create an OpenGL context to render the demo clips ({e}); MUJOCO_GL is "
            f"{os.environ.get('MUJOCO_GL', 'unset')!r}. Use MUJOCO_GL=egl, or install libosmesa6 and set "
            f"MUJOCO_GL=osmesa PYOPENGL_PLATFORM=osmesa, before Python starts"
        ) from e


def _keypoint_sources(model):
    """(name, kind, id, local offset) for the base, hips, knees and feet of the Go2 model."""
    import mujoco

    def body(name):
        i = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
        if i < 0:
            raise ValueError(
                f"the model has no body {name!r}; render_demo_clip needs the Go2 "
                f"body names of maroesl_jax.env.go2_model (base, FL_thigh, FL_calf, ...)"
            )
        return i

    out = [("base", body("base"), np.zeros(3))]
    for leg in FEET:
        out.append((f"{leg}_hip", body(f"{leg}_thigh"), np.zeros(3)))
        out.append((f"{leg}_knee", body(f"{leg}_calf"), np.zeros(3)))
        out.append((f"{leg}_foot", body(f"{leg}_calf"), np.array([go2.FOOT_OFFSET_X, 0.0, -go2.CALF_LENGTH])))
    return out


def _tint_floor(model, rgb) -> None:
    import mujoco

    gid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    if gid < 0:
        gid = int(np.argmax(np.asarray(model.geom_type) == mujoco.mjtGeom.mjGEOM_PLANE))
    mat = model.geom_matid[gid]
    if mat >= 0:
        model.mat_rgba[mat, :3] = rgb
    model.geom_rgba[gid, :3] = rgb


def _clip_frames(render: RenderConfig) -> int:
    """The number of frames of a clip, after checking its size and length."""
    width, height = render.size
    if width < 16 or height < 16:
        raise ValueError(f"clip size must be at least 16x16 pixels, got {render.size}")
    n = int(round(render.seconds * render.fps))
    if n < 2:
        raise ValueError(f"a clip needs at least 2 frames; got seconds={render.seconds}, fps={render.fps}")
    return n


def _open_writer(path: Path, render: RenderConfig):
    path.parent.mkdir(parents=True, exist_ok=True)
    width, height = render.size
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*render.codec), render.fps, (width, height))
    if not writer.isOpened():
        raise RuntimeError(
            f"OpenCV cannot write {path} with codec {render.codec!r}; try a .avi path with codec 'MJPG'"
        )
    return writer


def _shoot(renderer, data, free_cam, render: RenderConfig, backdrop: Backdrop, wall, sky_rgb):
    """One frame as float BGR (the model's sky replaced by the backdrop unless backdrop.sky is
    "model") and the camera's pinhole model."""
    import mujoco

    width, height = render.size
    renderer.disable_segmentation_rendering()
    renderer.update_scene(data, camera=free_cam)
    if not render.shadows:
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = False
        renderer.scene.flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = False
    rgb = renderer.render()
    pin = _gl_pinhole(renderer.scene, width, height)
    bgr = rgb[:, :, ::-1].astype(np.float32)
    if backdrop.sky != "model":
        renderer.enable_segmentation_rendering()
        renderer.update_scene(data, camera=free_cam)
        seg = renderer.render()
        sky = seg[:, :, 0] < 0
        if wall is not None:
            back = _wall_view(wall, pin, width, height, backdrop.wall_distance).astype(np.float32)
        else:
            back = np.broadcast_to(sky_rgb, bgr.shape)
        bgr = np.where(sky[:, :, None], back, bgr)
    return bgr, pin


def _render_frames(
    model, motion, cam_path: "CameraPath", render: RenderConfig, backdrop: Backdrop, seed: int, path: Path
) -> tuple[dict, list]:
    """Pose the model frame by frame (kinematically), render and write the clip at `path`; the
    keypoints' pixel positions {name: [T, 2]} and the cameras per frame."""
    import mujoco

    width, height = render.size
    n = len(cam_path.distance)
    rng = np.random.default_rng(seed)
    data = mujoco.MjData(model)
    free_cam = mujoco.MjvCamera()
    free_cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    sources = _keypoint_sources(model)
    wall = _wall_texture(backdrop.texture_seed) if backdrop.sky == "texture" else None
    sky_rgb = None if isinstance(backdrop.sky, str) else np.array(backdrop.sky[::-1]) * 255.0
    writer = _open_writer(path, render)
    keypoints = {name: np.zeros((n, 2)) for name, _, _ in sources}
    cams = []
    renderer = _make_renderer(model, height, width)
    try:
        for i in range(n):
            data.qpos[:3] = motion.base_pos[i]
            data.qpos[3:7] = motion.base_quat[i]
            data.qpos[7:19] = motion.joint_angles[i]
            mujoco.mj_forward(model, data)
            free_cam.lookat[:] = cam_path.lookat[i]
            free_cam.distance = cam_path.distance[i]
            free_cam.azimuth = cam_path.azimuth[i]
            free_cam.elevation = cam_path.elevation[i]
            bgr, pin = _shoot(renderer, data, free_cam, render, backdrop, wall, sky_rgb)
            if render.noise_std > 0:
                bgr = bgr + rng.normal(0.0, render.noise_std, bgr.shape)
            writer.write(np.clip(bgr, 0, 255).astype(np.uint8))
            for name, bid, offset in sources:
                world = data.xpos[bid] + data.xmat[bid].reshape(3, 3) @ offset
                keypoints[name][i] = pin.project(world)
            cams.append(pin.to_dict())
    finally:
        renderer.close()
        writer.release()
    return keypoints, cams


def _ground_truth(
    spec: GaitSpec,
    render: RenderConfig,
    camera: CameraConfig,
    cam_path: "CameraPath",
    motion,
    t: np.ndarray,
    keypoints: dict,
    cams: list,
    seed: int,
    path: Path,
) -> dict:
    n = len(t)
    return dict(
        gait=spec.name,
        gait_spec=spec.to_dict(),
        fps=render.fps,
        n_frames=n,
        size=list(render.size),
        seconds=n / render.fps,
        camera_mode=camera.mode,
        camera_azimuth_deg=float(cam_path.azimuth.mean()),
        camera_distance=float(cam_path.distance.mean()),
        direction="left_to_right",
        body_length_m=BODY_LENGTH_M,
        speed_body_lengths_per_s=spec.forward_speed / BODY_LENGTH_M,
        noise_std=render.noise_std,
        seed=seed,
        video=path.name,
        time=t.tolist(),
        contact=motion.contact.astype(int).tolist(),
        foot_phase=np.round(motion.foot_phase, 6).tolist(),
        swing_phase=[
            [None if math.isnan(x) else round(float(x), 6) for x in row] for row in motion.swing_progress
        ],
        keypoints_px={k: np.round(v, 3).tolist() for k, v in keypoints.items()},
        keypoint_definitions=dict(
            base="base body origin",
            hip="thigh (hip-pitch) joint, *_thigh body origin",
            knee="knee joint, *_calf body origin",
            foot="foot sphere centre",
            pixels="(u, v): u to the right, v down, origin at the top-left corner of the frame",
        ),
        base_pos=np.round(motion.base_pos, 6).tolist(),
        joint_angles=np.round(motion.joint_angles, 6).tolist(),
        cameras=cams,
        feet=list(FEET),
    )


def render_demo_clip(
    spec: GaitSpec,
    path: str | os.PathLike,
    *,
    model=None,
    render: RenderConfig = RenderConfig(),
    camera: CameraConfig = CameraConfig(),
    backdrop: Backdrop = Backdrop(),
    body: BodyMotionConfig = BodyMotionConfig(),
    seed: int = 0,
    write_json: bool = True,
) -> dict:
    """Render `spec` as a side-view clip at `path` and return its ground truth.

    model: a mujoco.MjModel with the Go2 tree (defaults to go2_model.load_mj_model("full")).
    The ground truth dict holds the GaitSpec, fps, n_frames, size, camera per frame, foot
    contacts [T, 4], foot clocks and swing progress [T, 4], and pixel positions of the base,
    hips, knees and feet [T, 2]. It is also written to `<path stem>.json` unless write_json
    is False.
    """
    if model is None:
        from maroesl_jax.env import go2_model

        model = go2_model.load_mj_model(collision="full")
    else:
        model = _copy_model(model)
    width, height = render.size
    n = _clip_frames(render)
    t = np.arange(n) / render.fps
    motion = reference_motion(spec, t, x0=-0.5 * spec.forward_speed * t[-1], body=body)
    fovy = float(model.vis.global_.fovy)
    cam_path = camera_path(camera, motion.base_pos[:, 0], t, width / height, fovy)
    if backdrop.floor_rgb is not None:
        _tint_floor(model, backdrop.floor_rgb)
    path = Path(path)
    keypoints, cams = _render_frames(model, motion, cam_path, render, backdrop, seed, path)
    truth = _ground_truth(spec, render, camera, cam_path, motion, t, keypoints, cams, seed, path)
    if write_json:
        path.with_suffix(".json").write_text(json.dumps(truth))
    return truth


def _copy_model(model):
    import copy

    return copy.copy(model)


def load_ground_truth(video_path: str | os.PathLike) -> dict:
    """Read the JSON ground truth written next to a demo clip."""
    p = Path(video_path).with_suffix(".json")
    if not p.exists():
        raise FileNotFoundError(f"no ground truth next to {video_path}: expected {p}")
    return json.loads(p.read_text())


def demo_spec(gait: str, **overrides) -> GaitSpec:
    """The spec a demo clip plays: the gait's defaults at a speed that keeps a static side
    camera close enough for the legs to be a few pixels wide at 320x240."""
    speeds = {"trot": 0.35, "pace": 0.3, "bound": 0.4, "pronk": 0.25, "walk": 0.2}
    spec = GaitSpec.for_gait(gait)
    fields = dict(forward_speed=speeds.get(spec.name, 0.3))
    fields.update(overrides)
    return GaitSpec.for_gait(spec.name, **fields)


def write_demo_clips(
    out_dir: str | os.PathLike,
    gaits: Sequence[str] = DEMO_GAITS,
    seconds: float = 5.0,
    size: tuple[int, int] = (320, 240),
    seed: int = 0,
    pan: bool = False,
    noise: float = 2.0,
    fps: float = 30.0,
    model=None,
    backdrop: Backdrop = Backdrop(),
) -> dict[str, dict[str, Path]]:
    """Render one clip per gait into out_dir: `<gait>.mp4` + `<gait>.json` (`<gait>_pan.*` with pan).

    Returns {gait: {"video": path, "truth": path}}.
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    render = RenderConfig(size=tuple(size), fps=fps, seconds=seconds, noise_std=noise)
    cam = CameraConfig(mode="pan" if pan else "static")
    result = {}
    manifest = {}
    for k, gait in enumerate(gaits):
        spec = demo_spec(gait)
        stem = f"{spec.name}_pan" if pan else spec.name
        video = out / f"{stem}.mp4"
        render_demo_clip(
            spec,
            video,
            model=model,
            render=render,
            camera=cam,
            backdrop=dataclasses.replace(backdrop, texture_seed=seed + k),
            seed=seed + k,
        )
        result[spec.name] = {"video": video, "truth": video.with_suffix(".json")}
        manifest[spec.name] = dict(
            video=video.name, truth=video.with_suffix(".json").name, gait_spec=spec.to_dict(), camera=cam.mode
        )
    (out / ("manifest_pan.json" if pan else "manifest.json")).write_text(json.dumps(manifest, indent=1))
    return result
