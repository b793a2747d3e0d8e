"""Video-in throughput on the CPU: Farneback flow frames/s at 480p, and the wall time to analyse
a 10 s clip end to end (decode, flow, selection, gait analysis).

Prints one JSON line. `--tiny` shrinks everything for a smoke test.

    python benchmarks/video_throughput.py            # full: 480p flow, 10 s clip
    python benchmarks/video_throughput.py --tiny     # seconds
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import tempfile
import time
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import cv2  # noqa: E402
import numpy as np  # noqa: E402


def textured_frames(n: int, width: int, height: int, seed: int = 0) -> list[np.ndarray]:
    """Gray frames of a textured scene panning 3 px/frame with a blob moving against it."""
    rng = np.random.default_rng(seed)
    scene = cv2.GaussianBlur(rng.integers(0, 255, (height, width + 3 * n + 64), dtype=np.uint8), (0, 0), 2.0)
    blob = cv2.GaussianBlur(rng.integers(0, 255, (height // 4, width // 6), dtype=np.uint8), (0, 0), 1.5)
    out = []
    for i in range(n):
        f = scene[:, 3 * i : 3 * i + width].copy()
        y, x = height // 2, (width // 4 + 7 * i) % (width - blob.shape[1])
        f[y : y + blob.shape[0], x : x + blob.shape[1]] = blob
        out.append(f)
    return out


def bench_flow(width: int, height: int, pairs: int) -> dict:
    from maroesl_jax.video import flow

    frames = textured_frames(pairs + 1, width, height)
    flow.dense_flow(frames[0], frames[1])  # warm-up (allocations, thread pool)
    t0 = time.perf_counter()
    for a, b in zip(frames[:-1], frames[1:]):
        flow.dense_flow(a, b)
    dt = time.perf_counter() - t0
    t1 = time.perf_counter()
    summary = flow.summarize_flow(np.stack(frames))
    dt_sum = time.perf_counter() - t1
    return dict(
        size=[width, height],
        pairs=pairs,
        flow_frames_per_s=pairs / dt,
        flow_ms_per_pair=1e3 * dt / pairs,
        summarize_frames_per_s=pairs / dt_sum,
        camera_moving_fraction=float(summary.camera_moving.mean()),
    )


def bench_analysis(seconds: float, size: tuple[int, int], fps: float, k: int, workdir: Path) -> dict:
    from maroesl_jax.evaluation import demo_clips
    from maroesl_jax.video import analysis

    spec = demo_clips.demo_spec("trot", stride_hz=2.6)
    video = workdir / "bench_trot.mp4"
    t0 = time.perf_counter()
    demo_clips.render_demo_clip(
        spec,
        video,
        render=demo_clips.RenderConfig(size=size, fps=fps, seconds=seconds),
        camera=demo_clips.CameraConfig(mode="pan"),
    )
    render_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    res = analysis.analyze_video(video, k=k)
    analyse_s = time.perf_counter() - t1
    return dict(
        clip_seconds=seconds,
        clip_size=list(size),
        clip_fps=fps,
        k=k,
        analyse_s=analyse_s,
        analyse_x_realtime=seconds / analyse_s,
        render_s=render_s,
        working_size=list(res.frame_size),
        gait=res.gait,
        stride_hz=round(res.stride_hz, 3),
        true_stride_hz=spec.stride_hz,
    )


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--tiny", action="store_true", help="small sizes for a smoke test")
    p.add_argument("--pairs", type=int, default=60, help="flow pairs to time at 480p")
    p.add_argument("--clip-seconds", type=float, default=10.0)
    p.add_argument("--clip-size", default="854x480", help="source size of the analysed clip, WxH")
    p.add_argument("--k", type=int, default=16)
    p.add_argument("--threads", type=int, default=None, help="cv2.setNumThreads (default: OpenCV's choice)")
    args = p.parse_args(argv)
    if args.threads is not None:
        cv2.setNumThreads(args.threads)
    pairs = 6 if args.tiny else args.pairs
    clip_seconds = 1.5 if args.tiny else args.clip_seconds
    clip_size = (320, 240) if args.tiny else tuple(int(v) for v in args.clip_size.lower().split("x"))
    with tempfile.TemporaryDirectory(prefix="video_bench_") as d:
        flow_480 = bench_flow(854, 480, pairs)
        ana = bench_analysis(clip_seconds, clip_size, 30.0, args.k, Path(d))
    out = dict(
        benchmark="video_throughput",
        tiny=args.tiny,
        device="cpu",
        flow_fps_480p=round(flow_480["flow_frames_per_s"], 2),
        flow_ms_per_pair_480p=round(flow_480["flow_ms_per_pair"], 2),
        summarize_fps_480p=round(flow_480["summarize_frames_per_s"], 2),
        analyse_clip_s=round(ana["analyse_s"], 2),
        analyse_x_realtime=round(ana["analyse_x_realtime"], 2),
        clip=dict(
            seconds=ana["clip_seconds"],
            size=ana["clip_size"],
            fps=ana["clip_fps"],
            working_size=ana["working_size"],
            k=ana["k"],
        ),
        gait=ana["gait"],
        stride_hz=ana["stride_hz"],
        true_stride_hz=ana["true_stride_hz"],
        render_clip_s=round(ana["render_s"], 2),
        cpu_count=os.cpu_count(),
        cv2_threads=cv2.getNumThreads(),
        opencv=cv2.__version__,
        python=platform.python_version(),
        load_avg_1m=round(os.getloadavg()[0], 2),
    )
    print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
