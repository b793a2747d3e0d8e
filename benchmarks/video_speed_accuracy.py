"""How well the video analysis reads a clip's speed (body lengths per second), on rendered clips.

    MUJOCO_GL=osmesa python benchmarks/video_speed_accuracy.py      # CPU, about a minute

Renders each gait with a static and a panning camera (the video tests' clips: 4 s, 30 fps,
320x240, stride frequencies off the defaults), runs `analyze_video` and prints, per clip, the
measured and true speed in body lengths/s, their ratio, and the body length and trunk speed
the measurement used (px). `learn` turns the measured speed into the Go2's command unless
design.forward_speed is set. One JSON line per clip, then a summary line.
"""

from __future__ import annotations

import json
import sys
import tempfile
from pathlib import Path

import numpy as np

CLIPS = {  # name: (gait, stride_hz, camera mode), as tests/video_fixtures.py
    "trot": ("trot", 2.8, "static"),
    "pace": ("pace", 2.2, "static"),
    "bound": ("bound", 2.5, "static"),
    "pronk": ("pronk", 2.1, "static"),
    "trot_pan": ("trot", 2.3, "pan"),
    "pace_pan": ("pace", 2.6, "pan"),
    "bound_pan": ("bound", 2.2, "pan"),
    "pronk_pan": ("pronk", 1.8, "pan"),
}


def measure(path: Path) -> dict:
    from maroesl_jax.video import analysis as va

    clip = va.read_clip(path)
    result, diag = va.analyze_clip(clip, k=16)
    summary = diag.summary
    track = va.track_subject(summary.small_flows)
    sig = va.body_signals(summary, track, 0.5 * (clip.times[1:] + clip.times[:-1]), clip.fps)
    speed_px = float(np.median(sig.forward))
    cells = va.body_length_cells(summary.small_flows, track, sig.direction, speed_px)
    cell_px = clip.size[0] / summary.small_flows.shape[2]
    return dict(
        measured_bl_per_s=result.speed_body_lengths_per_s,
        trunk_px_per_frame=round(speed_px, 3),
        body_length_px=None if cells is None else round(cells * cell_px, 1),
    )


def main() -> int:
    from maroesl_jax.evaluation import demo_clips as dc

    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        for i, (name, (gait, hz, mode)) in enumerate(CLIPS.items()):
            path = Path(tmp) / f"{name}.mp4"
            truth = dc.render_demo_clip(
                dc.demo_spec(gait, stride_hz=hz),
                path,
                render=dc.RenderConfig(seconds=4.0, fps=30.0),
                camera=dc.CameraConfig(mode=mode),
                seed=len(name),
            )
            m = measure(path)
            true_bl = truth["speed_body_lengths_per_s"]
            ratio = None if m["measured_bl_per_s"] is None else m["measured_bl_per_s"] / true_bl
            ratios.append(ratio)
            print(
                json.dumps(
                    dict(
                        bench="video_speed_accuracy",
                        clip=name,
                        camera=mode,
                        true_bl_per_s=round(true_bl, 3),
                        ratio=None if ratio is None else round(ratio, 3),
                        **m,
                    )
                ),
                flush=True,
            )
    got = [r for r in ratios if r is not None]
    print(
        json.dumps(
            dict(
                bench="video_speed_accuracy",
                part="summary",
                clips=len(ratios),
                measured=len(got),
                ratio_min=round(min(got), 3) if got else None,
                ratio_max=round(max(got), 3) if got else None,
                within_20_percent=sum(0.8 <= r <= 1.2 for r in got),
            )
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
