"""experiments/dtw_gait_matrix.py on kinematic playback (no policies, no video): the motion
features ignore posture and stride amplitude, the setups are sim2sim.demo_dtw's, and every
gait's clip is nearest to its own gait's playback."""

import numpy as np
import pytest
from script_loader import load_script


@pytest.fixture(scope="module")
def M():
    return load_script("experiments/dtw_gait_matrix.py")


def _fake_clip(gait: str, seconds: float = 3.0, fps: float = 30.0, size=(320, 240)) -> dict:
    """Clip ground truth as `maroesl demo-clips` writes it (the fields the matrix reads), from
    playback of the demo spec seen by a static side camera."""
    import mujoco

    from maroesl_jax.env.go2_model import load_mj_model
    from maroesl_jax.evaluation.keypoints import (
        KEYPOINT_NAMES,
        free_camera,
        keypoint_sites,
        keypoint_world,
        reference_qpos,
    )
    from maroesl_jax.evaluation.demo_clips import demo_spec

    model = load_mj_model("full")
    spec = demo_spec(gait)
    qpos = reference_qpos(spec, seconds, fps)
    cam = free_camera((0.05, 0.0, 0.30), 2.6, 90.0, -6.0, float(model.vis.global_.fovy), size)
    data, sources = mujoco.MjData(model), keypoint_sites(model)
    pts = []
    for q in qpos:
        data.qpos[:] = q
        mujoco.mj_kinematics(model, data)
        pts.append(cam.project(keypoint_world(model, data, sources)))
    pts = np.asarray(pts)
    cam_d = dict(
        pos=cam.pos.tolist(),
        forward=cam.forward.tolist(),
        up=cam.up.tolist(),
        fx=cam.f,
        fy=cam.f,
        cx=cam.cx,
        cy=cam.cy,
    )
    return dict(
        gait=gait,
        gait_spec=spec.to_dict(),
        fps=fps,
        size=list(size),
        seconds=seconds,
        camera_mode="static",
        keypoints_px={n: pts[:, k].tolist() for k, n in enumerate(KEYPOINT_NAMES)},
        cameras=[cam_d] * len(qpos),
        base_pos=qpos[:, :3].tolist(),
    )


def test_motion_features_ignore_posture_zoom_and_amplitude(M):
    rng = np.random.default_rng(0)
    t = np.arange(60) / 30.0
    base = rng.normal(size=(13, 2)) * 20 + [160, 120]
    wave = np.sin(2 * np.pi * 2.5 * t)[:, None, None] * rng.normal(size=(13, 2)) * 3
    p = base + wave + np.stack([40 * t, 2 * np.sin(2 * np.pi * 2.5 * t)], -1)[:, None, :]  # walks right, bobs
    f = M.features(p, "motion")
    posture = rng.normal(size=(13, 2)) * 5  # another standing pose
    zoom = 1.7 * p + [30, -10]  # camera closer and moved
    bigger_stride = base + 2.5 * (p - base)  # all motion scaled up, pose kept
    for q in (p + posture, zoom, bigger_stride):
        assert np.allclose(M.features(q, "motion"), f, atol=1e-9)
    assert not np.allclose(M.features(p + posture, "pose"), M.features(p, "pose"), atol=1e-3)
    # the bob survives: per-frame centring would remove a pure vertical oscillation of all points
    assert np.sqrt(np.mean(M.features(p, "motion") ** 2)) > 0.1


def test_playback_matrix_diagonal_and_demo_dtw_setups(M):
    from maroesl_jax.evaluation.sim2sim import demo_dtw

    truths = {g: _fake_clip(g) for g in M.GAITS}
    rollouts = {g: M.playback_rollout(g, 5.0)[0] for g in M.GAITS}
    mats = M.dtw_matrices(rollouts, truths, [1.0])
    rows = list(M.GAITS)
    for name in ("side_pose", "clip_camera_motion"):
        v = M.verdict(mats[name], rows, rows, policy_rows=[])
        assert v["pass_all"], (name, mats[name])
        assert v["pass_policy_rows"] is None
    for name, camera, features in (("side_pose", "side", "pose"), ("clip_camera_motion", "clip", "motion")):
        ref = demo_dtw(
            rollouts["bound"], truths["trot"], slot=0, warmup_s=1.0, camera=camera, features=features
        )
        assert mats[name][rows.index("bound"), rows.index("trot")] == pytest.approx(ref, rel=1e-9)
    # the wrong gait is clearly further away with the motion features
    m = mats["clip_camera_motion"]
    assert (m.min(axis=0) == np.diag(m)).all() and (np.sort(m, axis=0)[1] - np.diag(m)).min() > 0.1


def test_policy_flag_parsing(M):
    paths = M.policy_paths(["pace=/x/pace", "trot=none"])
    assert paths["pace"] == "/x/pace" and paths["trot"] is None
    with pytest.raises(ValueError):
        M.policy_paths(["walk=/x"])
