"""Keypoint tracks: exact projections agree with the demo clips' ground truth and the rendered
pixels; the LK tracker follows the feet of a generated clip; keypoint DTW tells the gaits apart."""

import dataclasses

import mujoco
import numpy as np
import pytest

from maroesl_jax.env.go2_model import load_mj_model
from maroesl_jax.env.reference_motion import reference_motion
from maroesl_jax.evaluation import dtw as D
from maroesl_jax.evaluation import keypoints as K
from maroesl_jax.evaluation import demo_clips as dc

GAITS = ("trot", "pace", "bound", "pronk")


def _read(path):
    import cv2

    cap, frames = cv2.VideoCapture(str(path)), []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    return np.asarray(frames)


def _render_or_skip(fn, *a, **kw):
    try:
        return fn(*a, **kw)
    except (RuntimeError, K.RenderUnavailable) as e:
        if "OpenGL" in str(e) or "GL" in str(e):
            pytest.skip(f"no GL context on this machine: {e}")
        raise


@pytest.fixture(scope="module")
def trot_clip(tmp_path_factory):
    """A 3 s, 320x240 generated trot clip (textured backdrop, pixel noise) and its truth."""
    path = tmp_path_factory.mktemp("clip") / "trot.mp4"
    truth = _render_or_skip(
        dc.render_demo_clip,
        dc.demo_spec("trot"),
        path,
        render=dc.RenderConfig(size=(320, 240), fps=30, seconds=3.0),
    )
    return _read(path), truth


@pytest.fixture(scope="module")
def demo_truths(tmp_path_factory):
    """Ground truth of small clips of all four gaits (plain backdrop: quick to render)."""
    out = {}
    d = tmp_path_factory.mktemp("demos")
    for g in GAITS:
        out[g] = _render_or_skip(
            dc.render_demo_clip,
            dc.demo_spec(g),
            d / f"{g}.mp4",
            write_json=False,
            render=dc.RenderConfig(size=(160, 120), fps=20, seconds=4.0),
            backdrop=dc.Backdrop(sky="model"),
        )
    return out


def test_free_camera_projection_matches_demo_ground_truth(trot_clip):
    _, truth = trot_clip
    spec = dc.demo_spec("trot")
    t = np.asarray(truth["time"])
    motion = reference_motion(spec, t, x0=-0.5 * spec.forward_speed * t[-1])
    qpos = np.concatenate([motion.base_pos, motion.base_quat, motion.joint_angles], axis=1)
    m = load_mj_model("full")
    path = dc.camera_path(dc.CameraConfig(mode="static"), qpos[:, 0], t, 320 / 240, float(m.vis.global_.fovy))
    d = mujoco.MjData(m)
    gt = K.KeypointTrack.from_ground_truth(truth)
    for i in range(0, len(t), 10):
        d.qpos[:] = qpos[i]
        mujoco.mj_forward(m, d)
        pin = K.free_camera(
            path.lookat[i],
            path.distance[i],
            path.azimuth[i],
            path.elevation[i],
            float(m.vis.global_.fovy),
            (320, 240),
        )
        np.testing.assert_allclose(pin.project(K.keypoint_world(m, d)), gt.points[i], atol=0.05)


def test_model_camera_projection_lands_on_the_rendered_feet():
    m = load_mj_model("full")
    qpos = K.reference_qpos(dc.demo_spec("bound"), 0.5, 20)
    track = K.project_qpos(m, qpos, 20, camera="side", size=(320, 240))
    d = mujoco.MjData(m)
    r = _render_or_skip(mujoco.Renderer, m, 240, 320)
    try:
        r.enable_segmentation_rendering()
        for i in range(len(qpos)):
            d.qpos[:] = qpos[i]
            mujoco.mj_forward(m, d)
            r.update_scene(d, camera="side")
            seg = r.render()
            for leg in ("FR", "RR"):  # near side: never hidden
                u, v = track.points[i, K.KEYPOINT_NAMES.index(f"{leg}_foot")]
                geom = seg[int(v), int(u), 0]
                assert geom >= 0 and m.geom_bodyid[geom] == m.body(f"{leg}_calf").id, (i, leg)
    finally:
        r.close()


def test_lk_tracker_follows_the_feet(trot_clip):
    frames, truth = trot_clip
    gt = K.KeypointTrack.from_ground_truth(truth).select(K.FOOT_KEYPOINTS).points
    tracked = K.track_points(frames, gt[0])
    err = np.linalg.norm(tracked - gt, axis=-1)  # [T, 4] FL, FR, RL, RR
    assert np.isfinite(err).all(), "no foot track may be lost"
    near = err[:, [1, 3]]  # right feet face the camera
    far = err[:, [0, 2]]  # left feet pass behind the near legs
    assert np.median(near) < 1.5 and np.percentile(near, 90) < 3.0 and near.max() < 8.0
    assert np.median(far) < 12.0
    # Without the background mask and the re-anchoring, plain LK does much worse.
    import cv2

    gray = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames]
    p, plain = gt[0].astype(np.float32).reshape(-1, 1, 2), [gt[0]]
    for a, b in zip(gray[:-1], gray[1:]):
        p, _, _ = cv2.calcOpticalFlowPyrLK(a, b, p, None, winSize=(13, 13), maxLevel=3)
        plain.append(p.reshape(-1, 2))
    plain_near = np.linalg.norm(np.asarray(plain) - gt, axis=-1)[:, [1, 3]]
    assert np.median(plain_near) > 3 * np.median(near)


def test_auto_selected_points_are_low_points_on_the_subject(trot_clip):
    frames, truth = trot_clip
    tracks = K.track_subject_points(frames, truth["fps"])
    gt = K.KeypointTrack.from_ground_truth(truth)
    legs = gt.points[:, 1:]  # hips, knees, feet
    lo, hi = legs.min(axis=1) - 8.0, legs.max(axis=1) + 8.0
    assert np.median(tracks.coverage()) >= 10
    pts = tracks.points
    valid = np.isfinite(pts[..., 0])
    inside = (pts >= lo[:, None]) & (pts <= hi[:, None])
    assert inside.all(axis=-1)[valid].mean() > 0.97
    base_y = gt.points[:, 0, 1]
    assert (pts[..., 1] > base_y[:, None])[valid].mean() > 0.9, "points should sit below the trunk"


def test_moving_camera_is_refused():
    rng = np.random.default_rng(0)
    texture = (rng.random((120, 400, 3)) * 255).astype(np.uint8)
    frames = np.stack([texture[:, 3 * t : 3 * t + 160] for t in range(40)])
    with pytest.raises(K.MovingCameraError, match="static"):
        K.subject_masks(frames)


def test_keypoint_dtw_prefers_the_same_gait(demo_truths):
    """Generated clips vs kinematic playback of each gait (other speed, stride frequency, start
    phase and frame rate, projected through the model's trackcom side camera): the matching
    gait has the smallest DTW, for all four gaits."""
    m = load_mj_model("full")
    rollouts = {}
    for g in GAITS:
        base = dc.demo_spec(g)
        spec = dataclasses.replace(
            base, stride_hz=base.stride_hz * 1.1, forward_speed=base.forward_speed * 1.3
        )
        rollouts[g] = K.project_qpos(m, K.reference_qpos(spec, 4.0, 50, phase0=0.37), 50, camera="side")
    demos = {g: K.KeypointTrack.from_ground_truth(demo_truths[g]) for g in GAITS}
    dist, rows, cols = D.dtw_matrix(demos, rollouts, band=0.1)
    assert rows == cols == list(GAITS)
    for i, g in enumerate(GAITS):
        others = np.delete(dist[i], i)
        assert dist[i, i] < others.min(), f"{g}: {dict(zip(GAITS, np.round(dist[i], 3)))}"
