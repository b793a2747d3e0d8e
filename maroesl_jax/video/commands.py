"""CLI: `maroesl analyze VIDEO`."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np


def _crop(text: str) -> tuple[int, int, int, int]:
    try:
        parts = tuple(int(v) for v in text.replace("x", ",").split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--crop wants X,Y,W,H in source pixels, got {text!r}") from None
    if len(parts) != 4:
        raise argparse.ArgumentTypeError(f"--crop wants 4 integers X,Y,W,H, got {text!r}")
    return parts  # type: ignore[return-value]


def register(subparsers) -> None:
    p = subparsers.add_parser(
        "analyze",
        help="frames for the VLM and the gait (class, stride frequency) of one video",
        description="Read a clip, pick K frames by motion (and K uniformly, the baseline), and "
        "estimate the gait from optical flow. Prints a summary and writes the "
        "comparison figure, or prints one JSON object with --json.",
    )
    p.add_argument("video", help="the clip (any container/codec OpenCV's FFmpeg reads)")
    p.add_argument("--k", type=int, default=16, help="frames to select (default 16; SDS uses 64)")
    p.add_argument(
        "--gait",
        default=None,
        help="gait class hint (trot, pace, bound, pronk, walk); "
        "replaces the estimated class, keeps the measured stride",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object and nothing else")
    p.add_argument("--start", type=float, default=None, help="start of the part to analyse, s")
    p.add_argument("--end", type=float, default=None, help="end of the part to analyse, s")
    p.add_argument("--crop", type=_crop, default=None, help="crop box X,Y,W,H in source pixels")
    p.add_argument(
        "--fps",
        type=float,
        default=None,
        help="the clip's true frame rate, where the file's timing is "
        "wrong (slow-motion phone clips, GIFs made for browsers)",
    )
    p.add_argument(
        "--figure",
        default=None,
        help="where to write the diagnostic figure: subject boxes, leg signals, "
        "spectrum, evidence, then the frame selection (default: <video "
        "stem>_selection.png in the current directory)",
    )
    p.add_argument("--grid", default=None, help="also write the motion-aware frame grid (PNG) here")
    p.add_argument(
        "--sds-grid",
        default=None,
        help="also write the SDS baseline grid: 64 uniformly sampled frames (fewer if the clip is shorter)",
    )
    p.add_argument(
        "--camera-motion",
        choices=("similarity", "affine", "median", "none"),
        default="similarity",
        help="camera-motion compensation: RANSAC similarity (pan, zoom, roll; default) or affine fit "
        "to tracked points, one median translation, or none",
    )
    p.set_defaults(handler=run_analyze)


def run_analyze(args) -> int:
    from maroesl_jax.video import analysis, grid, io as vio, flow as flowlib, selection
    from maroesl_jax.gait import canonical_gait

    try:
        if args.gait is not None:
            canonical_gait(args.gait)
        if args.k < 1:
            raise ValueError(f"--k must be >= 1, got {args.k}")
        clip = analysis.read_clip(args.video, start=args.start, end=args.end, crop=args.crop, fps=args.fps)
        config = analysis.AnalysisConfig(camera=flowlib.CameraMotionConfig(method=args.camera_motion))
        result, diag = analysis.analyze_clip(clip, k=args.k, gait_hint=args.gait, config=config)
    except (vio.VideoError, ValueError) as e:
        print(f"maroesl analyze: {e}", file=sys.stderr)
        return 2
    from maroesl_jax.video.figure import gait_figure

    try:  # output paths: a message, not a traceback
        if args.grid:
            grid.save_png(args.grid, grid.make_grid(clip.frames, result.frames_motion, fps=clip.fps))
        if args.sds_grid:
            sds = selection.uniform_indices(clip.n_frames, min(selection.SDS_NUM_FRAMES, clip.n_frames))
            grid.save_png(args.sds_grid, grid.make_grid(clip.frames, sds, fps=clip.fps))
        if args.json:
            print(json.dumps(result.to_json_dict()))
            return 0 if result.shows_motion() else 2
        figure = Path(args.figure) if args.figure else Path(f"{Path(args.video).stem}_selection.png")
        img = grid.comparison_figure(
            clip.frames,
            result.motion_scores,
            result.frames_motion,
            result.frames_uniform,
            result.selection_reasons,
            fps=clip.fps,
            title=f"{Path(args.video).name}: motion score and selected frames",
        )
        grid.save_png(figure, np.vstack([gait_figure(clip.frames, result, diag), img]))
    except OSError as e:
        detail = f"could not write {e.filename}: {e.strerror}" if e.strerror else str(e)
        print(
            f"maroesl analyze: {detail}; give a writable path (--figure, --grid, --sds-grid)", file=sys.stderr
        )
        return 2
    print(summary_text(result))
    print(f"comparison figure: {figure}")
    if args.grid:
        print(f"frame grid: {args.grid}")
    if args.sds_grid:
        print(f"SDS grid: {args.sds_grid}")
    if not result.shows_motion():  # the numbers above describe noise: say so, as `learn` does
        print(f"maroesl analyze: {result.no_motion_message()}", file=sys.stderr)
        return 2
    return 0


def summary_text(r) -> str:
    from maroesl_jax.video import gait_read

    speed = (
        "n/a (camera does not show the subject's advance)"
        if r.speed_body_lengths_per_s is None
        else f"{r.speed_body_lengths_per_s:.2f} body lengths/s, {r.direction.replace('_', ' ')}"
    )
    gait = r.gait + (" (from --gait)" if r.gait_from_hint else f" (confidence {r.gait_confidence:.2f})")
    if not r.gait_is_clear():
        gait += "; unclear: `learn` with the offline designer asks for --gait"
    probs = sorted(r.gait_probabilities.items(), key=lambda kv: -kv[1])
    lines = [
        f"video:     {r.path}  ({r.n_frames} frames, {r.fps:.3g} fps, {r.duration_s:.2f} s"
        + (f", {r.n_corrupt} corrupt frames skipped" if r.n_corrupt else "")
        + ")",
        f"gait:      {gait}",
    ]
    if probs and not r.gait_from_hint:
        lines.append("classes:   " + ", ".join(f"{k} {v:.2f}" for k, v in probs if v >= 0.01))
        lines += [f"evidence:  {line}" for line in gait_read.describe(r.evidence)]
    lines += [
        f"stride:    {r.stride_hz:.2f} Hz (periodicity {r.stride_confidence:.2f})",
        f"speed:     {speed}; commanded {r.gait_spec.forward_speed} m/s",
        f"camera:    {'moving' if r.camera_moving_fraction > 0.5 else 'static'} "
        f"({100 * r.camera_moving_fraction:.0f} % of frame pairs compensated); subject from {r.subject}, "
        f"frames {r.subject_frames[0]}-{max(r.subject_frames[0], r.subject_frames[1] - 1)}",
        f"frames (motion-aware, K={len(r.frames_motion)}): {list(r.frames_motion)}",
        f"frames (uniform,      K={len(r.frames_uniform)}): {list(r.frames_uniform)}",
        f"gait spec: {r.gait_spec}",
    ] + [f"note:      {n}" for n in r.notes]
    return "\n".join(lines)
