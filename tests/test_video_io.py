"""Video reading: working size, trimming, crop, corrupt frames, and every bad-input error."""

import cv2
import numpy as np
import pytest

from maroesl_jax.video import io as vio
from video_fixtures import moving_square_frames, write_frames


def _corrupt_mjpeg_frames(path, frames_to_break):
    """Overwrite the JPEG data of chosen frames in an MJPG AVI with zeros (decoder fails)."""
    data = bytearray(path.read_bytes())
    soi = [i for i in range(len(data) - 1) if data[i] == 0xFF and data[i + 1] == 0xD8]
    for k in frames_to_break:
        start, end = soi[k], soi[k + 1] if k + 1 < len(soi) else len(data)
        data[start : end - 8] = bytes(end - 8 - start)
    path.write_bytes(bytes(data))


def test_reads_frames_times_and_fps(tmp_path):
    p = write_frames(tmp_path / "a.avi", moving_square_frames(40), fps=25)
    clip = vio.read_video(p)
    assert clip.frames.shape == (40, 120, 160, 3) and clip.frames.dtype == np.uint8
    assert clip.fps == pytest.approx(25.0, rel=1e-3)
    assert clip.times[0] == 0.0 and np.allclose(np.diff(clip.times), 0.04, atol=1e-3)
    assert clip.n_corrupt == 0 and not clip.variable_fps
    assert clip.duration == pytest.approx(1.6, abs=1e-3)


def test_odd_size_is_downscaled_keeping_aspect(tmp_path):
    frames = [cv2.resize(f, (853, 479)) for f in moving_square_frames(12)]
    clip = vio.read_video(write_frames(tmp_path / "odd.avi", frames), max_side=320, min_seconds=0)
    sw, sh = clip.source_size  # the MJPG encoder may round odd sizes to even ones
    assert abs(sw - 853) <= 1 and abs(sh - 479) <= 1
    w, h = clip.size
    assert w == 320 and h == round(sh * 320 / sw)
    assert clip.scale == pytest.approx(320 / sw, rel=1e-3)


def test_small_clip_is_not_upscaled(tmp_path):
    clip = vio.read_video(
        write_frames(tmp_path / "s.avi", moving_square_frames(12)), max_side=640, min_seconds=0
    )
    assert clip.size == (160, 120)


def test_grayscale_video_and_alpha_frames_become_bgr(tmp_path):
    gray = [cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in moving_square_frames(12)]
    clip = vio.read_video(write_frames(tmp_path / "g.avi", gray), min_seconds=0)
    assert clip.frames.shape[-1] == 3
    # Decoders may hand over 1-channel or BGRA frames: both normalise to BGR uint8.
    bgra = np.zeros((4, 5, 4), np.uint8)
    bgra[..., 2] = 200
    bgra[..., 3] = 255
    bgra[0, 0, 3] = 0
    out = vio.to_bgr(bgra)
    assert out.shape == (4, 5, 3)
    assert tuple(out[1, 1]) == (0, 0, 200) and tuple(out[0, 0]) == (128, 128, 128)
    assert vio.to_bgr(np.zeros((4, 5), np.uint8)).shape == (4, 5, 3)
    assert vio.to_bgr(np.zeros((4, 5, 1), np.uint8)).shape == (4, 5, 3)
    assert vio.to_bgr(np.full((4, 5, 3), 65535, np.uint16)).max() == 255


def test_rgba_png_sequence_reads(tmp_path):
    for i, f in enumerate(moving_square_frames(10)):
        rgba = np.dstack([f, np.full(f.shape[:2], 255, np.uint8)])
        cv2.imwrite(str(tmp_path / f"f_{i:03d}.png"), rgba)
    clip = vio.read_video(tmp_path / "f_%03d.png", min_seconds=0.0)
    assert clip.n_frames == 10 and clip.frames.shape[-1] == 3


def test_corrupt_frames_are_skipped_and_counted(tmp_path):
    p = write_frames(tmp_path / "c.avi", moving_square_frames(40), fps=20)
    _corrupt_mjpeg_frames(p, [10, 11, 25])
    clip = vio.read_video(p)
    assert clip.n_frames == 37
    assert clip.n_corrupt == 3
    # Timestamps keep the real time of the frames after the gaps.
    assert clip.times[10] == pytest.approx(12 / 20, abs=1e-3)


def test_trim_and_crop(tmp_path):
    p = write_frames(tmp_path / "t.avi", moving_square_frames(50), fps=25)
    clip = vio.read_video(p, start=0.4, end=1.6, crop=(20, 10, 100, 80), min_seconds=0.5)
    assert clip.n_frames == 30 and clip.start_s == pytest.approx(0.4, abs=1e-3)
    assert clip.size == (100, 80) and clip.crop == (20, 10, 100, 80)
    assert clip.times[0] == 0.0


def test_variable_frame_rate_signal_resampling():
    times = np.array([0.0, 0.03, 0.07, 0.10, 0.15, 0.18, 0.20])
    values = 2.0 * times
    grid, out = vio.resample_uniform(times, values, fps=50)
    assert np.allclose(np.diff(grid), 0.02)
    assert np.allclose(out, 2.0 * grid)


# --- every bad input has a clear error naming the file and the problem -------------------


def test_missing_file(tmp_path):
    p = tmp_path / "nope.mp4"
    with pytest.raises(vio.VideoNotFoundError) as e:
        vio.read_video(p)
    assert str(p) in str(e.value) and "no such file" in str(e.value)
    assert isinstance(e.value, FileNotFoundError) and e.value.problem == "missing"


def test_unreadable_container(tmp_path):
    p = tmp_path / "fake.mp4"
    p.write_text("this is a text file, not a video\n" * 50)
    with pytest.raises(vio.VideoDecodeError) as e:
        vio.read_video(p)
    msg = str(e.value)
    assert str(p) in msg and "cannot open this file as a video" in msg and "ffmpeg" in msg


def test_empty_file(tmp_path):
    p = tmp_path / "empty.mp4"
    p.write_bytes(b"")
    with pytest.raises(vio.VideoDecodeError, match="empty"):
        vio.read_video(p)


def test_zero_decodable_frames(tmp_path):
    p = write_frames(tmp_path / "dead.avi", moving_square_frames(12))
    _corrupt_mjpeg_frames(p, range(12))
    with pytest.raises(vio.NoFramesError) as e:
        vio.read_video(p)
    msg = str(e.value)
    assert str(p) in msg and "no frame decodes" in msg and e.value.problem == "no_frames"


def test_container_without_frames(tmp_path):
    p = tmp_path / "noframes.avi"
    w = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    w.release()
    with pytest.raises(vio.VideoError) as e:
        vio.read_video(p)
    assert str(p) in str(e.value) and e.value.problem in ("no_frames", "unreadable")


def test_clip_too_short_for_a_fast_stride(tmp_path):
    p = write_frames(tmp_path / "short.avi", moving_square_frames(9), fps=30)  # 0.3 s
    with pytest.raises(vio.ClipTooShortError) as e:
        vio.read_video(p)
    msg = str(e.value)
    assert str(p) in msg and "too short" in msg and "0.30 s" in msg and "strides" in msg
    # 0.4 s is enough to decode: whether it holds 1.5 strides is the analysis's question.
    assert vio.read_video(write_frames(tmp_path / "ok.avi", moving_square_frames(12), fps=30)).n_frames == 12


def test_trim_leaving_too_little_is_too_short(tmp_path):
    p = write_frames(tmp_path / "long.avi", moving_square_frames(60), fps=30)  # 2 s
    with pytest.raises(vio.ClipTooShortError, match="too short"):
        vio.read_video(p, start=1.8)


def test_gif_runs_at_its_mean_frame_delay():
    # Encoders round 30 fps to 30/40/30 ms: the mean is the rate the frames were taken at.
    rounded = np.cumsum([0, 30, 40, 30, 30, 40, 30])
    assert np.allclose(np.diff(vio.gif_times(rounded)), 1 / 30, atol=2e-3)


def test_gif_file_time_base_and_fps_override(tmp_path):
    pil = pytest.importorskip("PIL.Image")
    frames = [pil.fromarray(f[:, :, ::-1]) for f in moving_square_frames(20)]
    p = tmp_path / "fast.gif"
    frames[0].save(p, save_all=True, append_images=frames[1:], duration=20, loop=0)
    clip = vio.read_video(p)
    assert clip.fps == pytest.approx(50.0, rel=0.01) and clip.duration == pytest.approx(0.4, rel=0.01)
    slow = vio.read_video(p, fps=10.0)
    assert slow.fps == pytest.approx(10.0) and slow.duration == pytest.approx(2.0)
    with pytest.raises(vio.BadTrimError, match="--fps"):
        vio.read_video(p, fps=0.0)


def test_repeated_frames_are_dropped_and_keep_their_times(tmp_path):
    frames = moving_square_frames(30)
    doubled = [f for f in frames for _ in range(2)]  # a 30 fps clip written at 60 fps
    clip = vio.read_video(write_frames(tmp_path / "dup.avi", doubled, fps=60))
    assert clip.n_repeats == 30 and clip.n_frames == 30
    assert clip.fps == pytest.approx(30.0, rel=0.02)
    kept = vio.read_video(write_frames(tmp_path / "dup2.avi", doubled, fps=60), keep_repeats=True)
    assert kept.n_frames == 60 and kept.n_repeats == 0


def test_letterbox_bars_are_cut(tmp_path):
    frames = []
    for f in moving_square_frames(30, size=(160, 120)):
        g = np.zeros((160, 160, 3), np.uint8)
        g[20:140] = f
        frames.append(g)
    clip = vio.read_video(write_frames(tmp_path / "lb.avi", frames), max_side=320)
    assert clip.size == (160, 120) and clip.crop == (0, 20, 160, 120)


def test_bad_trim_and_crop_arguments(tmp_path):
    p = write_frames(tmp_path / "x.avi", moving_square_frames(40), fps=20)
    with pytest.raises(vio.BadTrimError, match="must be after --start"):
        vio.read_video(p, start=1.0, end=0.5)
    with pytest.raises(vio.BadTrimError, match="no frames between"):
        vio.read_video(p, start=5.0)
    with pytest.raises(vio.BadTrimError, match="outside the 160x120 frame"):
        vio.read_video(p, crop=(100, 0, 100, 50))
    with pytest.raises(vio.BadTrimError, match="non-positive"):
        vio.read_video(p, crop=(0, 0, 0, 50))


def test_cli_reports_bad_input_without_traceback(tmp_path, capsys):
    from maroesl_jax.cli import main

    p = tmp_path / "fake.mp4"
    p.write_text("not a video")
    assert main(["analyze", str(p), "--json"]) == 2
    err = capsys.readouterr().err
    assert "cannot open this file as a video" in err and str(p) in err and "Traceback" not in err
    assert main(["analyze", str(tmp_path / "missing.mp4")]) == 2
    assert "no such file" in capsys.readouterr().err
