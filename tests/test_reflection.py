"""video.reflection: a floor that mirrors the subject is found at the subject's ground line, and a
subject without a reflection keeps its box."""

import cv2
import numpy as np
import pytest

from video_fixtures import write_frames

from maroesl_jax.video import analysis, reflection
from maroesl_jax.video import io as vio

W, H, GROUND = 240, 200, 110  # frame size; the row on which the feet stand


def _subject_layer(t: float) -> np.ndarray:
    """[H, W] float image of a walker whose trunk moves right and whose four legs swing, with
    their feet on GROUND; 0 where there is no subject."""
    layer = np.zeros((H, W), np.float32)
    x = 40 + 30 * t
    cv2.rectangle(layer, (int(x), 62), (int(x) + 70, 80), 200, -1)
    cv2.circle(layer, (int(x) + 76, 66), 7, 230, -1)
    for hip, phase in ((8, 0.0), (14, 0.5), (56, 0.5), (62, 0.0)):
        swing = np.sin(2 * np.pi * (2.0 * t + phase))
        lift = max(0.0, swing) * 10
        foot = (int(x + hip + 12 * swing), int(GROUND - lift))
        knee = (int(x + hip + 4 + 6 * swing), int(95 - lift / 2))
        cv2.line(layer, (int(x) + hip, 80), knee, 160, 4)
        cv2.line(layer, knee, foot, 120, 4)
    return layer


def _clip(
    mirror: float, n: int = 48, fps: float = 24.0, tall_box: bool = False, frame_h: int = H, pan_px=0.0
):
    """(frames [n, frame_h, W] uint8, subject boxes of the pairs [n-1, 4]); the camera pans by
    pan_px a frame (the picture moves left), and frame_h < H crops the frame's bottom."""
    rng = np.random.default_rng(0)
    floor = cv2.GaussianBlur(rng.uniform(60, 120, (H, 2 * W)).astype(np.float32), (0, 0), 1.5)
    frames = []
    for k in range(n):
        layer = np.zeros((H, 2 * W), np.float32)
        layer[:, :W] = _subject_layer(k / fps)
        img = floor.copy()
        if mirror > 0:  # the copy upside down under the feet, blended into the floor
            flipped = np.zeros_like(layer)
            depth = H - GROUND - 1
            flipped[GROUND + 1 :] = layer[GROUND - depth : GROUND][::-1]
            img = np.where(flipped > 0, (1 - mirror) * img + mirror * flipped, img)
        img = np.where(layer > 0, layer, img)
        shift = np.float32([[1, 0, -pan_px * k], [0, 1, 0]])
        img = cv2.warpAffine(img, shift, (W, H), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
        frames.append(np.clip(img[:frame_h], 0, 255).astype(np.uint8))
    gray = np.stack(frames)
    # A silhouette's box takes the copy in; tall_box: as tall without one (floor under the feet).
    bottom = GROUND + (GROUND - 55) * (1.0 if mirror > 0 or tall_box else 0.0) + 2
    mid = np.arange(n - 1) + 0.5
    xs = 40 + 30 * mid / fps - pan_px * mid
    boxes = np.stack([xs - 5, np.full(n - 1, 55.0), xs + 95, np.full(n - 1, min(bottom, frame_h - 1))], 1)
    return gray, boxes


def _line_error(boxes: np.ndarray, share: float) -> float:
    line = boxes[0, 1] + share * (boxes[0, 3] - boxes[0, 1])
    return abs(line - GROUND) / (boxes[0, 3] - boxes[0, 1])


def test_a_floor_reflection_is_cut_at_the_feet():
    gray, boxes = _clip(mirror=0.35)
    share, score = reflection.mirror_line(gray, boxes)
    assert share is not None and score >= reflection.MIRROR_MIN
    assert _line_error(boxes, share) <= 0.06
    cut = reflection.cut_boxes(boxes, share)
    assert np.allclose(cut[:, 3], boxes[0, 1] + share * (boxes[0, 3] - boxes[0, 1]))
    assert np.array_equal(cut[:, :3], boxes[:, :3])


def test_the_cut_holds_where_the_reflection_reaches_the_frame_bottom():
    # The box ends 3 px above the frame's bottom: a window held inside the frame would move up.
    gray, boxes = _clip(mirror=0.35, frame_h=170)
    share, _ = reflection.mirror_line(gray, boxes)
    assert share is not None and _line_error(boxes, share) <= 0.06


def test_a_panning_camera_is_taken_out_before_the_mirror_test():
    gray, boxes = _clip(mirror=0.35, pan_px=2.0)
    camera = np.tile(np.float64([[1, 0, -2.0], [0, 1, 0]]), (len(boxes), 1, 1))
    share, score = reflection.mirror_line(gray, boxes, camera)
    assert share is not None and score >= reflection.MIRROR_MIN and _line_error(boxes, share) <= 0.06
    camera[::3] = np.nan  # pairs whose camera fit failed are left out
    share, _ = reflection.mirror_line(gray, boxes, camera)
    assert share is not None and _line_error(boxes, share) <= 0.06
    none, _ = reflection.mirror_line(*_clip(mirror=0.0, tall_box=True, pan_px=2.0)[:1], boxes, camera)
    assert none is None


@pytest.mark.parametrize("tall_box", [False, True])
def test_no_reflection_leaves_the_box_alone(tall_box):
    gray, boxes = _clip(mirror=0.0, tall_box=tall_box)
    share, score = reflection.mirror_line(gray, boxes)
    assert share is None and score < reflection.MIRROR_MIN


@pytest.mark.parametrize("bad", [np.zeros((1, 4)), np.full((5, 4), np.nan)])
def test_too_few_or_missing_boxes_say_nothing(bad):
    gray = np.zeros((len(bad) + 1, 40, 40), np.uint8)
    assert reflection.mirror_line(gray, bad) == (None, 0.0)


@pytest.mark.parametrize("mirror", [0.6, 0.0])
def test_analysis_cuts_the_reflection_off_the_subject_box(tmp_path, mirror):
    gray, _ = _clip(mirror=mirror, n=72)
    path = write_frames(tmp_path / "walker.avi", [np.repeat(g[..., None], 3, -1) for g in gray], fps=24.0)
    a, diag = analysis.analyze_clip(vio.read_video(path))
    cut = [n for n in a.notes if "mirrors the subject" in n]
    bottom = float(np.median(diag.view.boxes[:, 3]))
    if mirror:
        assert cut and diag.view.reflection_cut is not None
        assert abs(bottom - GROUND) <= 4, bottom  # the silhouette's box reached the copy's bottom
    else:
        assert not cut and diag.view.reflection_cut is None and bottom <= GROUND + 6
