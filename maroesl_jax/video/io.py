"""Reading a user's clip into frames the rest of the pipeline can trust.

Real clips are messy: phone videos have variable frame rates, odd sizes, sometimes a gray or
alpha channel, and a few packets that do not decode. `read_video` returns BGR uint8 frames at
a working size (the long side at most `max_side`, aspect kept), their timestamps, and a count
of the frames it had to skip. Every failure raises a `VideoError` subclass whose message names
the file, the problem, and what to do about it.
"""

from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import cv2
import numpy as np

# Decoding refuses only clips too short to hold 1.5 strides of the fastest gait we read
# (~4 Hz); the analysis refuses a longer one that holds fewer than MIN_STRIDES strides at the
# stride frequency it finds (video.analysis).
MIN_SECONDS = 0.35
MIN_STRIDES = 1.5
MIN_FRAMES = 8
# GIF delays under 20 ms are shown at 100 ms by browsers. We keep the file's delays: on the dev
# clips a GIF at 10-20 ms delays matches the same footage's MP4 only at its own delays (the
# browser's time base would make a Go1 pace at 0.6 Hz); `fps=` overrides a wrong time base.
# A frame in which almost no pixel (a share under DUPLICATE_SHARE) differs from the one before
# by more than DUPLICATE_LEVEL grey levels repeats it: an encoder or a frame-rate conversion
# inserted it. Repeats are dropped and the other frames keep their times.
DUPLICATE_LEVEL = 12
DUPLICATE_SHARE = 2e-4
DEFAULT_MAX_SIDE = 320
# Stop reading after this many failed decodes in a row: the stream has ended or is ruined.
MAX_CONSECUTIVE_FAILURES = 16
FALLBACK_FPS = 30.0


class VideoError(ValueError):
    """A clip that cannot be used. `path` is the file, `problem` a short machine-readable tag."""

    def __init__(self, path, problem: str, message: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(f"{path}: {message}")


class VideoNotFoundError(VideoError, FileNotFoundError):
    def __init__(self, path, message: str):
        VideoError.__init__(self, path, "missing", message)


class VideoDecodeError(VideoError):
    def __init__(self, path, message: str):
        super().__init__(path, "unreadable", message)


class NoFramesError(VideoError):
    def __init__(self, path, message: str):
        super().__init__(path, "no_frames", message)


class ClipTooShortError(VideoError):
    def __init__(self, path, message: str):
        super().__init__(path, "too_short", message)


class BadTrimError(VideoError):
    def __init__(self, path, message: str):
        super().__init__(path, "bad_trim", message)


@dataclasses.dataclass(frozen=True)
class VideoClip:
    """Decoded frames of one clip at the working size.

    frames: [T, H, W, 3] uint8 BGR. times: [T] seconds from the first kept frame.
    source_indices: [T] index of each frame among the decodable frames of the file.
    fps: effective frame rate (1 / median frame interval); source_fps: what the container says.
    n_corrupt: frames that failed to decode and were skipped. scale: working / source pixels.
    crop: (x, y, w, h) in source pixels, or None. start_s: where the kept part begins in the file.
    n_repeats: frames dropped as repeats of the one before (see repeated_frames).
    """

    path: str
    frames: np.ndarray
    times: np.ndarray
    source_indices: np.ndarray
    fps: float
    source_fps: float
    n_corrupt: int
    source_size: tuple[int, int]
    scale: float
    crop: tuple[int, int, int, int] | None
    start_s: float
    variable_fps: bool
    n_repeats: int = 0

    @property
    def n_frames(self) -> int:
        return int(self.frames.shape[0])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height) of the working frames."""
        return int(self.frames.shape[2]), int(self.frames.shape[1])

    @property
    def duration(self) -> float:
        return float(self.times[-1] - self.times[0]) + 1.0 / self.fps if self.n_frames else 0.0

    def gray(self) -> np.ndarray:
        """[T, H, W] uint8 luminance."""
        return np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in self.frames])

    def frame_intervals(self) -> np.ndarray:
        """[T-1] seconds between consecutive kept frames."""
        return np.diff(self.times)


def to_bgr(frame: np.ndarray) -> np.ndarray:
    """Any decoded frame (gray HxW, HxWx1, BGR, BGRA; uint8 or uint16) -> BGR uint8.

    Alpha is composited over mid-gray, so transparent areas become a flat, motionless
    background rather than black-or-garbage colour behind the subject.
    """
    f = np.asarray(frame)
    if f.dtype == np.uint16:
        f = (f >> 8).astype(np.uint8)
    elif f.dtype != np.uint8:
        f = np.clip(f, 0, 255).astype(np.uint8)
    if f.ndim == 2:
        return cv2.cvtColor(f, cv2.COLOR_GRAY2BGR)
    if f.ndim == 3 and f.shape[2] == 1:
        return cv2.cvtColor(f[:, :, 0], cv2.COLOR_GRAY2BGR)
    if f.ndim == 3 and f.shape[2] == 4:
        alpha = f[:, :, 3:4].astype(np.float32) / 255.0
        rgb = f[:, :, :3].astype(np.float32)
        return (rgb * alpha + 128.0 * (1.0 - alpha) + 0.5).astype(np.uint8)
    if f.ndim == 3 and f.shape[2] == 3:
        return f
    raise ValueError(f"unsupported frame shape {f.shape}")


def working_size(width: int, height: int, max_side: int) -> tuple[int, int]:
    """Downscale (never upscale) so the long side is at most max_side, keeping the aspect."""
    scale = min(1.0, max_side / max(width, height))
    return max(1, int(round(width * scale))), max(1, int(round(height * scale)))


def _check_crop(path, crop, width: int, height: int) -> tuple[int, int, int, int]:
    x, y, w, h = (int(v) for v in crop)
    if w <= 0 or h <= 0:
        raise BadTrimError(
            path,
            f"crop box {crop} has a non-positive width or height; give --crop X,Y,W,H "
            f"with W, H > 0 in source pixels",
        )
    if x < 0 or y < 0 or x + w > width or y + h > height:
        raise BadTrimError(
            path,
            f"crop box {crop} (x, y, w, h) is outside the {width}x{height} frame; "
            f"keep x + w <= {width} and y + h <= {height}",
        )
    if w < 16 or h < 16:
        raise BadTrimError(path, f"crop box {crop} is smaller than 16x16 pixels; nothing to analyse")
    return x, y, w, h


def _clean_times(raw_ms: list[float], n_good: list[int], fps: float) -> np.ndarray:
    """Timestamps (s) per kept frame; falls back to index / fps where the container gives none."""
    t = np.asarray(raw_ms, dtype=np.float64) / 1000.0
    idx = np.asarray(n_good, dtype=np.float64)
    if len(t) >= 2 and np.all(np.diff(t) > 0):
        return t
    return idx / fps


def is_gif(path: Path) -> bool:
    try:
        with open(path, "rb") as f:
            return f.read(6) in (b"GIF87a", b"GIF89a")
    except OSError:
        return False


def gif_times(raw_ms: list[float]) -> np.ndarray:
    """Uniform timestamps (s) at the GIF's mean frame delay.

    Encoders round a video's frame interval to whole centiseconds (30 fps becomes 30/40/30 ms),
    so the mean delay, not each one, is the rate the frames were taken at.
    """
    t = np.asarray(raw_ms, dtype=np.float64)
    if len(t) < 2:
        return np.zeros(len(t))
    return np.arange(len(t)) * float(np.mean(np.diff(t))) / 1000.0


def repeated_frames(frames: list[np.ndarray]) -> np.ndarray:
    """[T] bool: frame k repeats the last frame kept before it (see DUPLICATE_SHARE)."""
    out = np.zeros(len(frames), bool)
    last = None
    for k, f in enumerate(frames):
        g = cv2.cvtColor(f, cv2.COLOR_BGR2GRAY).astype(np.int16)
        if last is not None and float(np.mean(np.abs(g - last) > DUPLICATE_LEVEL)) < DUPLICATE_SHARE:
            out[k] = True
        else:
            last = g
    return out


def letterbox(frames_gray: np.ndarray, level: float = 24.0, still: float = 4.0) -> tuple[int, int, int, int]:
    """(x, y, w, h) inside the black (or flat) bars around a clip: border rows and columns that
    are dark and never change. The whole frame when there are none."""
    mean = frames_gray.mean(axis=0)
    std = frames_gray.std(axis=0)
    flat = (mean < level) & (std < still)
    rows, cols = flat.mean(axis=1) > 0.98, flat.mean(axis=0) > 0.98
    h, w = flat.shape

    def inner(mask):
        n = len(mask)
        a = 0
        while a < n and mask[a]:
            a += 1
        b = n
        while b > a and mask[b - 1]:
            b -= 1
        return a, b

    y0, y1 = inner(rows)
    x0, x1 = inner(cols)
    if y1 - y0 < 0.4 * h or x1 - x0 < 0.4 * w:  # a dark scene, not bars
        return 0, 0, w, h
    return x0, y0, x1 - x0, y1 - y0


def _sequence_file(pattern: Path, i: int) -> Path:
    try:
        return pattern.with_name(pattern.name % i)
    except (TypeError, ValueError):
        return pattern


def read_video(
    path: str | os.PathLike,
    *,
    start: float | None = None,
    end: float | None = None,
    crop: tuple[int, int, int, int] | None = None,
    max_side: int = DEFAULT_MAX_SIDE,
    min_seconds: float = MIN_SECONDS,
    max_frames: int | None = None,
    fps: float | None = None,
    keep_repeats: bool = False,
) -> VideoClip:
    """Decode `path` into a VideoClip.

    start, end: seconds into the file (trim). crop: (x, y, w, h) in source pixels, applied
    before downscaling. max_side: long side of the working frames. min_seconds: shortest
    usable clip (the analysis refuses clips shorter than MIN_STRIDES strides at the stride it
    finds). max_frames: stop after this many. fps: the clip's true frame rate where the file's
    timestamps are wrong (a slow-motion phone clip, a GIF made for browsers); frames are then
    evenly spaced at it. GIFs run at their mean frame delay (gif_times). Repeated frames are
    dropped unless keep_repeats (VideoClip.n_repeats counts them); black bars are cut off
    (VideoClip.crop says where, in source pixels).
    Raises VideoNotFoundError, VideoDecodeError, NoFramesError, ClipTooShortError, BadTrimError.
    """
    p = Path(path)
    sequence = "%" in p.name  # an image sequence pattern such as frames_%04d.png
    _check_request(p, sequence, start, end, fps)
    d = _decode(p, start, end, crop, max_side, max_frames)
    if d.n_good == 0:
        raise NoFramesError(
            p,
            f"the file opens but no frame decodes ({d.failures} failed reads, "
            f"{d.n_declared} frames declared by the container); the video stream is "
            f"empty or its codec is missing. Re-encode it with ffmpeg",
        )
    if not d.frames:
        raise BadTrimError(
            p,
            f"no frames between --start {start} s and --end {end} s; the clip holds "
            f"{d.n_good} frames ({d.n_good / d.fps_guess:.2f} s at {d.fps_guess:g} fps)",
        )
    frames, times, good_idx, n_repeats = d.frames, _frame_times(p, d, sequence, fps), d.good_idx, 0
    if not keep_repeats and len(frames) > MIN_FRAMES:
        frames, times, good_idx, n_repeats = _drop_repeats(frames, times, good_idx)
    start_s = float(times[0])
    times = times - times[0]
    dt = np.diff(times)
    # Repeats removed, the median interval can be a multiple of the frame time: the rate is
    # that of the frames kept.
    rate = float(1.0 / np.median(dt)) if len(dt) else d.fps_guess
    n = len(frames)
    duration = float(times[-1]) + 1.0 / rate if n else 0.0
    _check_length(p, n, duration, rate, min_seconds)
    stack, crop_box, size = np.stack(frames), d.crop_box, d.size
    if crop is None:
        stack, crop_box, size = _cut_letterbox(stack, d.src_size, size)
    scale = size[0] / (crop_box[2] if crop_box else d.src_size[0])
    return VideoClip(
        path=str(p),
        frames=stack,
        times=times,
        source_indices=np.asarray(good_idx),
        fps=rate,
        source_fps=d.source_fps,
        n_corrupt=int(d.failures),
        source_size=d.src_size,
        scale=float(scale),
        crop=crop_box,
        start_s=start_s,
        variable_fps=bool(len(dt) > 2 and np.std(dt) > 0.1 * np.median(dt)),
        n_repeats=n_repeats,
    )


def _frame_times(p: Path, d: "_Decoded", sequence: bool, fps: float | None) -> np.ndarray:
    """Seconds of each decoded frame: evenly spaced at a given `fps`, a GIF's own delays, else the
    container's timestamps cleaned of glitches."""
    if fps is not None:
        return np.arange(len(d.frames)) / float(fps)
    if not sequence and is_gif(p) and len(d.raw_ms) >= 2:
        return gif_times(d.raw_ms)
    return _clean_times(d.raw_ms, d.good_idx, d.fps_guess)


def _check_length(p: Path, n: int, duration: float, rate: float, min_seconds: float) -> None:
    if n == 1:
        raise ClipTooShortError(
            p,
            "holds a single frame (a still image?): reading a gait needs a video of the subject moving "
            "(or widen --start/--end)",
        )
    if n < MIN_FRAMES or duration + 1e-9 < min_seconds:
        raise ClipTooShortError(
            p,
            f"too short: {n} frames = {duration:.2f} s at {rate:.3g} fps; reading a gait needs at least "
            f"{MIN_FRAMES} frames and {min_seconds:.2f} s ({MIN_STRIDES:g} strides of a fast gait). "
            f"Use a longer clip (or widen --start/--end)",
        )


def _drop_repeats(frames: list, times: np.ndarray, good_idx: list) -> tuple[list, np.ndarray, list, int]:
    """The frames that are not repeats of the one before, their times and indices, and how many
    were dropped; a still clip stays as it is (no motion to read either way)."""
    repeats = repeated_frames(frames)
    if repeats.sum() >= 0.8 * len(frames):
        return frames, times, good_idx, 0
    keep = ~repeats
    kept = [f for f, k in zip(frames, keep) if k]
    return kept, times[keep], [i for i, k in zip(good_idx, keep) if k], int(repeats.sum())


def _check_request(
    p: Path, sequence: bool, start: float | None, end: float | None, fps: float | None
) -> None:
    """Refuse a missing or empty file and a trim or frame rate that cannot be meant, before decoding."""
    if sequence:
        if not any(_sequence_file(p, i).exists() for i in (0, 1)):
            raise VideoNotFoundError(
                p,
                f"image sequence pattern matches no file (looked for "
                f"{_sequence_file(p, 0).name} and {_sequence_file(p, 1).name})",
            )
    elif not p.exists():
        raise VideoNotFoundError(
            p, f"no such file; check the path (relative paths are taken from {Path.cwd()})"
        )
    elif p.is_dir():
        raise VideoNotFoundError(p, "is a directory, not a video file")
    elif p.stat().st_size == 0:
        raise VideoDecodeError(p, "the file is empty (0 bytes); the download or copy did not finish")
    if start is not None and end is not None and end <= start:
        raise BadTrimError(p, f"--end ({end} s) must be after --start ({start} s)")
    if start is not None and start < 0:
        raise BadTrimError(p, f"--start must be >= 0 s, got {start}")
    if fps is not None and not 0.1 <= fps <= 10000:
        raise BadTrimError(p, f"--fps must be a frame rate between 0.1 and 10000, got {fps}")


@dataclasses.dataclass
class _Decoded:
    """What the decoding loop found: the kept frames at the working size with their container
    timestamps (ms) and indices among the decodable frames, and the counts behind the errors."""

    source_fps: float
    fps_guess: float
    n_declared: int
    frames: list = dataclasses.field(default_factory=list)
    raw_ms: list = dataclasses.field(default_factory=list)
    good_idx: list = dataclasses.field(default_factory=list)
    n_good: int = 0
    failures: int = 0  # reads that failed inside the stream (corrupt frames)
    src_size: tuple[int, int] | None = None
    size: tuple[int, int] | None = None
    crop_box: tuple[int, int, int, int] | None = None


def _decode(p: Path, start, end, crop, max_side: int, max_frames: int | None) -> _Decoded:
    cap = cv2.VideoCapture(str(p))
    try:
        if not cap.isOpened():
            raise VideoDecodeError(
                p,
                "OpenCV/FFmpeg cannot open this file as a video: the container or "
                "codec is not supported or the file is damaged. Re-encode it, e.g. "
                "`ffmpeg -i IN -c:v libx264 -pix_fmt yuv420p OUT.mp4`",
            )
        source_fps = float(cap.get(cv2.CAP_PROP_FPS) or 0.0)
        d = _Decoded(
            source_fps=source_fps,
            fps_guess=source_fps if 1.0 <= source_fps <= 1000.0 else FALLBACK_FPS,
            n_declared=int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0),
        )
        pending = 0
        while True:
            ok = cap.grab()
            if not ok:
                pending += 1
                if pending >= MAX_CONSECUTIVE_FAILURES:
                    break
                continue
            ok, frame = cap.retrieve()
            if not ok or frame is None or frame.size == 0:
                pending += 1
                continue
            t_ms = float(cap.get(cv2.CAP_PROP_POS_MSEC))
            d.failures += pending
            pending = 0
            t_s = t_ms / 1000.0 if t_ms > 0 or d.n_good == 0 else d.n_good / d.fps_guess
            index = d.n_good
            d.n_good += 1
            if start is not None and t_s + 1e-9 < start:
                continue
            if end is not None and t_s >= end:
                break
            bgr = _working_frame(p, to_bgr(frame), d, crop, max_side)
            if bgr is None:
                continue
            d.frames.append(bgr)
            d.raw_ms.append(t_ms)
            d.good_idx.append(index)
            if max_frames is not None and len(d.frames) >= max_frames:
                break
        # Failures at the very end count as corrupt only where the container says frames remain.
        if pending and d.n_declared > 0:
            d.failures += min(pending, max(0, d.n_declared - d.n_good - d.failures))
    finally:
        cap.release()
    return d


def _working_frame(p: Path, bgr: np.ndarray, d: _Decoded, crop, max_side: int) -> np.ndarray | None:
    """The frame cropped and resized to the working size (fixed by the first frame); None for a
    frame of another size, a decoding glitch (counted as a failure)."""
    if d.src_size is None:
        d.src_size = (bgr.shape[1], bgr.shape[0])
        if crop is not None:
            d.crop_box = _check_crop(p, crop, *d.src_size)
        w0, h0 = (d.crop_box[2], d.crop_box[3]) if d.crop_box else d.src_size
        d.size = working_size(w0, h0, max_side)
    elif (bgr.shape[1], bgr.shape[0]) != d.src_size:
        d.failures += 1
        return None
    if d.crop_box is not None:
        x, y, w, h = d.crop_box
        bgr = bgr[y : y + h, x : x + w]
    if (bgr.shape[1], bgr.shape[0]) != d.size:
        bgr = cv2.resize(bgr, d.size, interpolation=cv2.INTER_AREA)
    return bgr


def _cut_letterbox(frames: np.ndarray, src_size, size):
    """(frames, crop box in source pixels or None, working size) with black bars cut off."""
    gray = np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames[:: max(1, len(frames) // 32)]])
    x, y, w, h = letterbox(gray.astype(np.float32))
    if (w, h) == (frames.shape[2], frames.shape[1]):
        return frames, None, size
    frames = np.ascontiguousarray(frames[:, y : y + h, x : x + w])
    to_src = src_size[0] / size[0]
    box = tuple(int(round(v * to_src)) for v in (x, y, w, h))
    return frames, box, (w, h)


def write_video(path: str | os.PathLike, frames, fps: float, codec: str | None = None) -> Path:
    """Write BGR uint8 frames; codec defaults to mp4v for .mp4 and MJPG otherwise."""
    p = Path(path)
    frames = list(frames)
    if not frames:
        raise ValueError(f"write_video({p}): no frames")
    h, w = frames[0].shape[:2]
    codec = codec or ("mp4v" if p.suffix.lower() == ".mp4" else "MJPG")
    writer = cv2.VideoWriter(str(p), cv2.VideoWriter_fourcc(*codec), float(fps), (w, h))
    if not writer.isOpened():
        raise RuntimeError(f"OpenCV cannot write {p} with codec {codec!r}")
    try:
        for f in frames:
            writer.write(to_bgr(f))
    finally:
        writer.release()
    return p


def resample_uniform(times: np.ndarray, values: np.ndarray, fps: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear interpolation of a signal sampled at `times` onto a uniform grid at `fps`.

    Used for motion signals of variable-frame-rate clips (and clips with skipped corrupt
    frames) before spectral analysis, which assumes uniform sampling.
    """
    times = np.asarray(times, dtype=np.float64)
    values = np.asarray(values, dtype=np.float64)
    n = max(2, int(math.floor((times[-1] - times[0]) * fps)) + 1)
    grid = times[0] + np.arange(n) / fps
    if values.ndim == 1:
        return grid, np.interp(grid, times, values)
    return grid, np.stack([np.interp(grid, times, values[:, j]) for j in range(values.shape[1])], axis=1)
