"""Synthetic demo clips: kinematic reference gait, leg IK, rendering and ground truth."""

import json

import numpy as np
import pytest

from maroesl_jax.env import constants as go2
from maroesl_jax.env import reference_motion as rm
from maroesl_jax.gait import GAIT_OFFSETS, GaitSpec
from maroesl_jax.evaluation import demo_clips as dc
from video_fixtures import clip

LEFT = np.array([True, False, True, False])


def test_leg_ik_inverts_leg_fk():
    rng = np.random.default_rng(0)
    q = np.stack([rng.uniform(-0.4, 0.4, 200), rng.uniform(0.2, 1.6, 200), rng.uniform(-2.5, -0.9, 200)], 1)
    for left in (True, False):
        p = rm.leg_fk(q, left)
        assert np.allclose(rm.leg_fk(rm.leg_ik(p, left), left), p, atol=1e-9)
        assert np.allclose(rm.leg_ik(p, left), q, atol=1e-7)


def test_home_pose_foot_matches_facts():
    # go2_facts: at (0, 0.9, -1.8) the FL foot is (+0.19216, +0.142, -0.26637) from the base.
    foot = rm.leg_fk(np.array([0.0, 0.9, -1.8]), True) + np.array([go2.HIP_OFFSET_X, go2.HIP_OFFSET_Y, 0.0])
    assert np.allclose(foot, [0.19216, 0.142, -0.26637], atol=2e-4)


@pytest.mark.parametrize("gait", ["trot", "pace", "bound", "pronk", "walk"])
def test_reference_motion_matches_the_spec(gait):
    spec = dc.demo_spec(gait, stride_hz=2.3)
    t = np.linspace(0, 4 / spec.stride_hz, 2000, endpoint=False)  # four whole strides
    m = rm.reference_motion(spec, t)
    # Contact pattern: duty factor and the spec's phase offsets.
    assert np.allclose(m.contact.mean(0), spec.duty, atol=0.02)
    for a in range(4):
        for b in range(4):
            same = abs(GAIT_OFFSETS[gait][a] - GAIT_OFFSETS[gait][b]) < 1e-9
            assert same == np.array_equal(m.contact[:, a], m.contact[:, b])
    # Stance feet stay put in the world; swing feet lift to the clearance.
    for f in range(4):
        c = m.contact[:, f]
        starts = np.flatnonzero(c[1:] & ~c[:-1]) + 1
        for s0 in starts:
            e = s0
            while e < len(c) and c[e]:
                e += 1
            seg = m.foot_world[s0:e, f]
            assert np.abs(seg - seg[0]).max() < 1e-9
        assert m.foot_world[:, f, 2].max() == pytest.approx(go2.FOOT_RADIUS + spec.foot_clearance, abs=2e-3)
    # The base advances at the commanded speed; joints stay inside the Go2 ranges.
    v = np.diff(m.base_pos[:, 0]) / np.diff(t)
    assert np.allclose(v, spec.forward_speed)
    q = m.joint_angles.reshape(-1, 4, 3)
    assert (q[..., 0] >= go2.HIP_RANGE[0]).all() and (q[..., 0] <= go2.HIP_RANGE[1]).all()
    assert (q[..., 2] >= go2.CALF_RANGE[0]).all() and (q[..., 2] <= go2.CALF_RANGE[1]).all()
    assert np.isnan(m.swing_progress[m.contact]).all()
    assert ((m.swing_progress[~m.contact] >= 0) & (m.swing_progress[~m.contact] < 1)).all()


def test_body_motion_follows_the_load_pattern():
    t = np.arange(0, 2.0, 1 / 200.0)
    trot = rm.reference_motion(dc.demo_spec("trot"), t)
    bound = rm.reference_motion(dc.demo_spec("bound"), t)
    pronk = rm.reference_motion(dc.demo_spec("pronk"), t)
    assert np.abs(trot.base_rpy[:, 1]).max() < 1e-9  # a trot stays level
    assert np.ptp(bound.base_rpy[:, 1]) > 0.15  # a bound pitches
    assert np.ptp(pronk.base_pos[:, 2]) > 3 * np.ptp(trot.base_pos[:, 2])  # a pronk flies


def test_ik_agrees_with_mujoco_forward_kinematics():
    import mujoco

    from maroesl_jax.env import go2_model

    model = go2_model.load_mj_model(collision="full")
    data = mujoco.MjData(model)
    feet = [
        mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_GEOM, f"{leg}_foot") for leg in ("FL", "FR", "RL", "RR")
    ]
    for gait in ("trot", "bound", "pronk"):
        m = rm.reference_motion(dc.demo_spec(gait), np.arange(0, 0.6, 1 / 30))
        for i in range(len(m.t)):
            data.qpos[:3], data.qpos[3:7], data.qpos[7:19] = m.base_pos[i], m.base_quat[i], m.joint_angles[i]
            mujoco.mj_forward(model, data)
            assert np.allclose(data.geom_xpos[feet], m.foot_world[i], atol=1e-6)


def test_rendered_clip_ground_truth():
    import cv2

    path, truth = clip("trot")
    saved = json.loads(path.with_suffix(".json").read_text())
    assert saved["n_frames"] == truth["n_frames"] == 120
    assert GaitSpec.from_dict(saved["gait_spec"]) == dc.demo_spec("trot", stride_hz=2.8)
    assert np.array(saved["contact"]).shape == (120, 4)
    assert len(saved["swing_phase"]) == 120 and len(saved["swing_phase"][0]) == 4
    for name in ("base", "FL_hip", "FR_knee", "RR_foot"):
        kp = np.array(saved["keypoints_px"][name])
        assert kp.shape == (120, 2)
        assert (
            (kp[:, 0] > 0).all()
            and (kp[:, 0] < 320).all()
            and (kp[:, 1] > 0).all()
            and (kp[:, 1] < 240).all()
        )
    # The robot walks left to right across a static camera.
    base = np.array(saved["keypoints_px"]["base"])
    assert base[-1, 0] - base[0, 0] > 80
    # Projections land on the right pixels: the near front foot (FR) is drawn green.
    cap = cv2.VideoCapture(str(path))
    hits = 0
    for i in range(0, 120, 10):
        cap.set(cv2.CAP_PROP_POS_FRAMES, i)
        ok, frame = cap.read()
        assert ok
        u, v = np.round(saved["keypoints_px"]["FR_foot"][i]).astype(int)
        win = frame[max(0, v - 2) : v + 3, max(0, u - 2) : u + 3].astype(int)
        green = (win[..., 1] > win[..., 2] + 40) & (win[..., 1] > win[..., 0] + 40)
        hits += bool(green.any())
    cap.release()
    assert hits >= 10


def test_pan_camera_moves_and_static_does_not():
    _, static = clip("trot")
    _, pan = clip("trot_pan")
    fwd_static = np.array([c["forward"] for c in static["cameras"]])
    fwd_pan = np.array([c["forward"] for c in pan["cameras"]])
    assert np.ptp(fwd_static, axis=0).max() < 1e-9
    assert np.ptp(fwd_pan[:, 0]) > 0.1  # the camera turns to follow
    assert pan["camera_mode"] == "pan"


def test_track_camera_looks_from_its_azimuth():
    """A three-quarter tracking view: the camera keeps the azimuth it is given, side views 90."""
    t = np.linspace(0.0, 2.0, 5)
    x = 0.4 * t
    rear = dc.camera_path(dc.CameraConfig(mode="track", azimuth_deg=125.0), x, t, 4 / 3, 45.0)
    side = dc.camera_path(dc.CameraConfig(mode="track"), x, t, 4 / 3, 45.0)
    assert np.all(rear.azimuth == 125.0) and np.all(side.azimuth == 90.0)
    np.testing.assert_allclose(rear.lookat, side.lookat)
    with pytest.raises(ValueError, match="azimuth"):
        dc.CameraConfig(mode="static", azimuth_deg=125.0)


def test_cli_writes_clips_with_ground_truth(tmp_path, capsys):
    from maroesl_jax.cli import main
    from maroesl_jax.video import io as vio

    out = tmp_path / "clips"
    assert (
        main(
            [
                "demo-clips",
                "--out",
                str(out),
                "--gaits",
                "trot,hop",
                "--seconds",
                "1.2",
                "--size",
                "160x120",
                "--noise",
                "0",
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    for gait in ("trot", "pronk"):  # "hop" is an alias of pronk
        video, truth = out / f"{gait}.mp4", out / f"{gait}.json"
        assert video.exists() and truth.exists() and str(video) in text
        clip_ = vio.read_video(video)
        assert clip_.n_frames == 36 and clip_.size == (160, 120)
        gt = json.loads(truth.read_text())
        assert gt["gait"] == gait and gt["fps"] == 30.0 and gt["size"] == [160, 120]
    manifest = json.loads((out / "manifest.json").read_text())
    assert set(manifest) == {"trot", "pronk"} and manifest["pronk"]["video"] == "pronk.mp4"
    assert main(["demo-clips", "--out", str(out), "--gaits", "moonwalk"]) == 2
    assert "unknown gait" in capsys.readouterr().err


def test_bad_configs_are_rejected():
    with pytest.raises(ValueError, match="mode"):
        dc.CameraConfig(mode="zoom")
    with pytest.raises(ValueError, match="sky"):
        dc.Backdrop(sky="clouds")
    with pytest.raises(ValueError, match="16x16"):
        dc.render_demo_clip(dc.demo_spec("trot"), "/tmp/never.mp4", render=dc.RenderConfig(size=(8, 8)))
