"""Gait analysis from video on rendered clips with known ground truth (static and panning)."""

import json

import numpy as np
import pytest

from maroesl_jax.gait import GaitSpec
from maroesl_jax.video import analysis
from video_fixtures import CLIPS, clip, moving_square_frames, write_frames

SYMMETRIC_OK = {"trot", "pace", "symmetric"}


@pytest.fixture(scope="module")
def results():
    """name -> (VideoAnalysis, ground truth), analysed once per module."""
    out = {}
    for name in CLIPS:
        path, truth = clip(name)
        out[name] = (analysis.analyze_video(path, k=16), truth)
    return out


@pytest.mark.parametrize("name", list(CLIPS))
def test_stride_frequency_within_10_percent(results, name):
    res, truth = results[name]
    true_hz = truth["gait_spec"]["stride_hz"]
    assert res.stride_hz == pytest.approx(true_hz, rel=0.10), (name, res.stride_hz, true_hz, res.evidence)
    assert res.gait_spec.stride_hz == pytest.approx(res.stride_hz)


@pytest.mark.parametrize("name", list(CLIPS))
def test_gait_class(results, name):
    res, truth = results[name]
    if truth["gait"] in ("bound", "pronk"):
        # The confidence is calibrated on third-party footage too (benchmarks/RESULTS.md): a clean
        # render of a bound still leaves some weight on a pronk.
        assert res.gait == truth["gait"], (name, res.gait, res.gait_probabilities, res.evidence)
        assert res.gait_confidence > 0.45
    else:
        assert res.gait in SYMMETRIC_OK, (name, res.gait, res.gait_probabilities, res.evidence)
    assert isinstance(res.gait_spec, GaitSpec)
    assert 0.0 <= res.gait_confidence <= 1.0 and 0.0 <= res.stride_confidence <= 1.0


def test_pan_is_detected_and_compensated(results):
    for name, (res, _) in results.items():
        moving = res.camera_moving_fraction
        assert (moving > 0.5) if name.endswith("_pan") else (moving == 0.0), (name, moving)
        # A pan turns the camera in place: one 2-D motion, no parallax, so it does not travel.
        assert not res.camera_travels, (name, res.notes)


@pytest.mark.parametrize("name", ["trot", "bound", "trot_pan"])
def test_direction_and_speed_in_body_lengths(results, name):
    res, truth = results[name]
    assert res.direction == "left_to_right"
    true_bl = truth["speed_body_lengths_per_s"]
    assert res.speed_body_lengths_per_s is not None
    # The flow's body length makes this rough: x0.55 to x1.6 of the truth (benchmarks/RESULTS.md).
    assert true_bl / 1.7 < res.speed_body_lengths_per_s < true_bl * 1.7, (
        res.speed_body_lengths_per_s,
        true_bl,
    )


def test_hint_overrides_class_but_keeps_measured_frequency(results):
    path, truth = clip("bound")
    hinted = analysis.analyze_video(path, k=8, gait_hint="trot")
    res, _ = results["bound"]
    assert hinted.gait == "trot" and hinted.gait_from_hint and hinted.gait_confidence == 1.0
    assert hinted.gait_spec.name == "trot"
    assert hinted.stride_hz == pytest.approx(res.stride_hz, rel=1e-6)
    assert hinted.gait_spec.stride_hz == pytest.approx(truth["gait_spec"]["stride_hz"], rel=0.10)
    with pytest.raises(ValueError, match="unknown gait"):
        analysis.analyze_video(path, gait_hint="moonwalk")


def test_no_periodic_motion_is_unknown(tmp_path):
    # A square drifting across the frame at constant speed: motion, but no stride.
    p = write_frames(tmp_path / "drift.avi", moving_square_frames(60, step=1.5), fps=30)
    res = analysis.analyze_video(p, k=8)
    assert res.gait == "unknown" or res.stride_confidence < 0.3
    d = res.to_json_dict()
    assert d["gait"] in ("trot", "pace", "bound", "pronk", "walk", "gallop", "unknown")


def test_cli_json(capsys):
    from maroesl_jax.cli import main

    path, truth = clip("pronk")
    assert main(["analyze", str(path), "--k", "12", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("gait", "gait_confidence", "stride_hz", "frames_motion", "frames_uniform", "motion_scores"):
        assert key in out
    assert out["gait"] in ("trot", "pace", "bound", "pronk", "walk", "gallop", "unknown")
    assert len(out["frames_motion"]) == 12 and len(out["frames_uniform"]) == 12
    assert len(out["motion_scores"]) == truth["n_frames"]
    assert all(0 <= i < truth["n_frames"] for i in out["frames_motion"])
    assert out["gait_spec"]["stride_hz"] == pytest.approx(out["stride_hz"], rel=1e-3)


def test_cli_summary_writes_figure(tmp_path, capsys):
    import cv2

    from maroesl_jax.cli import main

    path, _ = clip("trot")
    fig = tmp_path / "fig.png"
    grid = tmp_path / "grid.png"
    sds = tmp_path / "sds.png"
    assert (
        main(
            [
                "analyze",
                str(path),
                "--k",
                "8",
                "--figure",
                str(fig),
                "--grid",
                str(grid),
                "--sds-grid",
                str(sds),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "gait:" in text and "stride:" in text and str(fig) in text
    img = cv2.imread(str(fig))
    assert img is not None and img.shape[1] == 1280 and img.std() > 10
    assert cv2.imread(str(grid)) is not None
    # 64 uniform frames of 320x240 in an 8x8 grid, shrunk to at most 2048 px wide.
    sds_img = cv2.imread(str(sds))
    assert sds_img is not None and sds_img.shape[1] <= 2048 and sds_img.shape[0] > 8 * 100


def test_json_dict_is_serialisable(results):
    res, _ = results["pace"]
    d = res.to_json_dict()
    json.dumps(d)
    assert d["gait_class"] == res.gait
    assert np.isclose(d["stride_hz"], res.stride_hz, atol=1e-3)


def test_mirrored_clip_walks_right_to_left(tmp_path, results):
    import cv2

    path, truth = clip("bound")
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(cv2.flip(f, 1))
    cap.release()
    mirrored = write_frames(tmp_path / "mirrored.avi", frames, fps=truth["fps"])
    res = analysis.analyze_video(mirrored, k=8)
    assert res.direction == "right_to_left"
    assert res.gait == "bound"
    assert res.stride_hz == pytest.approx(truth["gait_spec"]["stride_hz"], rel=0.10)


def test_spec_speed_follows_measured_body_lengths(results):
    res, _ = results["trot"]
    lo, hi = analysis.GO2_GAIT_SPEED[res.gait_spec.name]
    assert res.gait_spec.forward_speed == pytest.approx(
        np.clip(res.speed_body_lengths_per_s * analysis.GO2_BODY_LENGTH_M, lo, hi), abs=1e-3
    )


def test_speed_is_clamped_to_what_the_go2_does_in_the_gait():
    # A bounding dog at 4 body lengths/s would ask the Go2 for 2.2 m/s.
    speed, clamped = analysis.go2_speed("bound", 4.0)
    assert clamped and speed == analysis.GO2_GAIT_SPEED["bound"][1] <= 1.0
    speed, clamped = analysis.go2_speed("trot", 1.0)
    assert not clamped and speed == pytest.approx(analysis.GO2_BODY_LENGTH_M, abs=1e-3)


def test_corrupt_frames_do_not_break_the_analysis(tmp_path):
    import cv2

    from test_video_io import _corrupt_mjpeg_frames

    path, truth = clip("pronk")
    cap = cv2.VideoCapture(str(path))
    frames = []
    while True:
        ok, f = cap.read()
        if not ok:
            break
        frames.append(f)
    cap.release()
    p = write_frames(tmp_path / "pronk_corrupt.avi", frames, fps=truth["fps"])
    _corrupt_mjpeg_frames(p, [15, 16, 50, 90])
    res = analysis.analyze_video(p, k=8)
    assert res.n_corrupt == 4 and res.n_frames == truth["n_frames"] - 4
    assert res.gait == "pronk"
    assert res.stride_hz == pytest.approx(truth["gait_spec"]["stride_hz"], rel=0.10)


def test_video_feature_dtw_finds_each_clips_own_gait(tmp_path):
    # Issue 22: likeness for any clip, in the analysis's own feature space. Stand-ins for the
    # rollouts: the same gaits rendered again at their default strides and another seed, at the
    # frame rate of learn's final video.
    from maroesl_jax.evaluation import demo_clips as dc
    from maroesl_jax.evaluation import likeness
    from maroesl_jax.pipeline.final import VIDEO_FPS

    gaits = ("trot", "pace", "bound", "pronk")
    clips = {g: likeness.leg_features(clip(g)[0]) for g in gaits}
    rollouts = {}
    for g in gaits:
        path = tmp_path / f"{g}_rollout.mp4"
        dc.render_demo_clip(
            dc.demo_spec(g),
            path,
            render=dc.RenderConfig(seconds=3.0, fps=VIDEO_FPS),
            seed=7,
            write_json=False,
        )
        rollouts[g] = likeness.leg_features(path)
    dist = np.array([[likeness.feature_dtw(clips[a], rollouts[b]) for b in gaits] for a in gaits])
    assert [gaits[j] for j in dist.argmin(axis=1)] == list(gaits), dist.round(3)
    # learn's final stage reads the clip's side in the background while MJX rolls out.
    import concurrent.futures as cf

    from maroesl_jax.pipeline.final import video_dtw

    ready = cf.Future()
    ready.set_result(clips["trot"])
    got = video_dtw(tmp_path / "trot_rollout.mp4", ready)
    assert got["video_dtw"] == pytest.approx(dist[0, 0]), got
    failed = cf.Future()
    failed.set_exception(ValueError("no subject whose legs could be read"))
    got = video_dtw(tmp_path / "trot_rollout.mp4", failed)
    assert got["video_dtw"] is None and "no subject" in got["video_dtw_note"], got


def test_blur_overlay_and_compression_do_not_change_the_reading(tmp_path):
    from maroesl_jax.video import footage

    path, truth = clip("bound")
    hz = footage.Hazards(
        zoom=0.0,
        shake_px=0.0,
        blur_px=5,
        reflection=0.0,
        occluder=False,
        overlay="REC 00:01",
        jpeg_quality=40,
    )
    res = analysis.analyze_video(footage.degrade(path, tmp_path / "bound_filmed.mp4", hz))
    assert res.gait == "bound", (res.gait_probabilities, res.evidence)
    assert res.stride_hz == pytest.approx(truth["gait_spec"]["stride_hz"], rel=0.10)


@pytest.mark.parametrize(
    "name,hazard",
    [("trot", dict(occluder=True)), ("pronk", dict(reflection=0.3)), ("bound", dict(rider=True))],
)
def test_a_post_crossing_a_floor_reflection_or_a_rider_gives_no_clear_wrong_gait(tmp_path, name, hazard):
    # The post and the reflection read a wrong class with confidence >= 0.6 over the whole clip
    # (walk, pace), which `learn` would train; each half of the clip read alone says the true gait,
    # so the reading is not steady. A rider makes the subject box taller than the body, so its
    # trunk band holds the rider and its leg band the trunk (session 16: bound 0.84 -> 0.36).
    from maroesl_jax.video import footage

    path, truth = clip(name)
    hz = footage.Hazards(
        **dict(
            dict(
                zoom=0.0,
                shake_px=0.0,
                blur_px=1,
                reflection=0.0,
                occluder=False,
                overlay="",
                jpeg_quality=100,
            ),
            **hazard,
        )
    )
    res = analysis.analyze_video(footage.degrade(path, tmp_path / f"{name}_hazard.mp4", hz))
    assert res.gait == name or not res.gait_is_clear(), (res.gait, res.gait_confidence, res.notes)
    if res.gait_is_clear():  # and what learn would train runs at the clip's stride
        assert res.stride_hz == pytest.approx(truth["gait_spec"]["stride_hz"], rel=0.10), res.evidence


def test_a_rider_needs_the_renders_keypoints(tmp_path):
    from maroesl_jax.video import footage

    path, _ = clip("bound")
    bare = tmp_path / "bare.mp4"
    bare.write_bytes(path.read_bytes())  # the clip without its ground truth beside it
    with pytest.raises(FileNotFoundError, match="keypoints"):
        footage.degrade(bare, tmp_path / "rider.mp4", footage.Hazards(rider=True))


def test_a_reading_neither_half_of_the_clip_gives_is_capped():
    from maroesl_jax.video.gait_read import steady_confidence

    walk_whole = {"trot": 0.1, "walk": 0.7}
    halves = [{"trot": 0.8, "walk": 0.05}, {"trot": 0.7, "walk": 0.1}]
    assert steady_confidence("walk", 0.73, halves) == (0.1, True)
    # One half agreeing, or too short to split: the whole clip's confidence stands.
    assert steady_confidence("trot", 0.67, [{"trot": 0.5, "pace": 0.4}, {"pace": 0.5, "trot": 0.45}]) == (
        0.67,
        False,
    )
    assert steady_confidence("walk", walk_whole["walk"], []) == (0.7, False)


def test_a_hand_held_camera_is_stabilized_and_the_legs_read(tmp_path):
    # A hand's sway (6 px, smoothed over 5 frames) and a slow zoom: no pixel keeps its background,
    # so the silhouettes come from frames warped onto one canvas (video.stabilize). Before, the
    # flow boxes spanned a textureless floor band and this clip read bound at 0.25, stride 5.6 Hz.
    from maroesl_jax.video import footage

    path, truth = clip("trot")
    hz = footage.Hazards(
        zoom=0.12,
        shake_px=6.0,
        shake_smooth=5.0,
        blur_px=1,
        reflection=0.0,
        occluder=False,
        overlay="",
        jpeg_quality=100,
    )
    res = analysis.analyze_video(footage.degrade(path, tmp_path / "trot_handheld.mp4", hz))
    assert res.subject == "stabilized silhouette"
    assert res.stride_hz == pytest.approx(truth["gait_spec"]["stride_hz"], rel=0.10), res.evidence
    assert res.gait in SYMMETRIC_OK, (res.gait, res.gait_probabilities)


def test_stabilized_canvas_maps_frames_onto_the_middle_one():
    from maroesl_jax.video import stabilize

    # Frame k -> k+1 shifts the picture 2 px right: frame k's pixel x sits at x + 2 (ref - k) in
    # the middle frame.
    shift = np.float32([[1, 0, 2.0], [0, 1, 0.0]])
    maps = stabilize.to_reference(np.stack([shift] * 10))
    assert (
        np.allclose(maps[5], np.eye(3))
        and np.allclose(maps[0][0, 2], 10.0)
        and np.allclose(maps[10][0, 2], -10.0)
    )
    placed = stabilize.canvas(maps, 320, 240)
    assert placed is not None and placed[1] == (340, 240)
    box = np.array([10.0, 20.0, 50.0, 60.0])
    back = stabilize.box_to_frame(stabilize.box_to_canvas(box, placed[0][3]), placed[0][3])
    assert np.allclose(back, box)
    # A camera that travels a frame's width and more is not stabilized (the floor's perspective).
    assert stabilize.canvas(stabilize.to_reference(np.stack([shift] * 80)), 320, 240) is None


def _tracking_clip(tmp_path, gait: str, stride_hz: float, seed: int, **camera):
    """A 4 s, 30 fps render of `gait` with the camera following the robot (CameraConfig "track")."""
    from maroesl_jax.evaluation import demo_clips as dc

    path = tmp_path / f"{gait}_track.mp4"
    dc.render_demo_clip(
        dc.demo_spec(gait, stride_hz=stride_hz),
        path,
        render=dc.RenderConfig(seconds=4.0, fps=30.0),
        camera=dc.CameraConfig(mode="track", **camera),
        seed=seed,
        write_json=False,
    )
    return path


def test_a_tracking_shot_of_a_pronk_gives_no_clear_alternating_gait(tmp_path):
    # The camera follows the robot: its legs' pattern once fit best at half the dominant frequency
    # (the near/far legs differ) and read pace at 1.0. Its body's rise is not trusted under a moving
    # camera; the moving corners' box holds the whole body and the legs read once per stride.
    res = analysis.analyze_video(_tracking_clip(tmp_path, "pronk", 2.1, seed=5))
    assert res.gait == "pronk" or not res.gait_is_clear(), (res.gait, res.gait_confidence, res.evidence)
    if res.gait == "pronk":
        assert res.stride_hz == pytest.approx(2.1, rel=0.10), res.evidence


def test_a_camera_that_travels_with_the_subject_gives_no_clear_gait(tmp_path):
    # A dolly shot that keeps pace with a bound: the floor's parallax leaves the camera's fit at
    # ~0.5 of the background, the body's measured rise is inflated 3-8x, and this clip read pronk
    # 0.66, clear, before the analysis knew that the camera travels.
    res = analysis.analyze_video(_tracking_clip(tmp_path, "bound", 2.3, seed=18, follow=1.0))
    assert res.camera_travels, (res.camera_moving_fraction, res.notes)
    assert res.gait == "bound" or not res.gait_is_clear(), (res.gait, res.gait_confidence, res.evidence)
    assert any("camera travels" in n for n in res.notes), res.notes
    assert res.to_json_dict()["camera_travels"] is True


def test_moving_corners_box_holds_the_cluster_that_moves_against_the_camera():
    from maroesl_jax.video import flow as flowlib

    gray = np.zeros((120, 160), np.uint8)
    spots = [(40, 30), (52, 34), (64, 30), (40, 50), (64, 52), (52, 56)]  # the subject's corners
    for x, y in spots + [(140, 100), (130, 12)]:  # two more, off the subject
        gray[y : y + 4, x : x + 4] = 255
    comp = np.zeros((120, 160, 2), np.float32)
    comp[24:64, 34:74, 0] = 3.0  # what the camera's motion does not explain
    comp[96:106, 136:146, 1] = 3.0  # one off-subject corner moves too: a cluster of its own
    box = flowlib.moving_corners_box(comp, gray)
    assert 36 <= box[0] <= 42 and 26 <= box[1] <= 32 and 64 <= box[2] <= 70 and 54 <= box[3] <= 62, box
    assert np.isnan(flowlib.moving_corners_box(np.zeros_like(comp), gray)).all()  # nothing moves


def test_a_close_pan_keeps_the_whole_body_in_the_box(tmp_path):
    # The camera turns to follow a robot 1.2 m away: its plain trunk has almost no flow of its own
    # against the background, so the flow blobs held a leg or two (the random-view renders: pan
    # boxes held a median 42 % of the keypoints). The corners that do not move with the
    # background hold the body.
    from maroesl_jax.evaluation import demo_clips as dc

    path = tmp_path / "trot_close_pan.mp4"
    truth = dc.render_demo_clip(
        dc.demo_spec("trot", stride_hz=2.2),
        path,
        render=dc.RenderConfig(seconds=4.0),
        camera=dc.CameraConfig(mode="pan", distance=1.2, elevation_deg=-8.0),
    )
    a, diag = analysis.analyze_clip(analysis.read_clip(path))
    assert a.subject == "moving corners"
    assert a.evidence["body_seen"] is False  # what the pan's compensation misses is in the body's rise
    keypoints = np.stack([np.asarray(v) for k, v in truth["keypoints_px"].items() if k != "base"], 1)
    start, stop = diag.view.frames
    inside = []
    for k in range(start, stop - 1):
        x0, y0, x1, y1 = diag.view.boxes[k]
        p = keypoints[k]
        inside.append(np.mean((p[:, 0] >= x0) & (p[:, 0] <= x1) & (p[:, 1] >= y0) & (p[:, 1] <= y1)))
    assert np.percentile(inside, 20) >= 0.75, np.percentile(inside, [20, 50])
    assert a.stride_hz == pytest.approx(2.2, rel=0.10), a.evidence
    assert a.gait in SYMMETRIC_OK, (a.gait, a.gait_probabilities)
