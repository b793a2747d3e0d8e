"""The gait analysis on our rendered clips with one real-footage hazard at a time (video.footage).

  MUJOCO_GL=osmesa python benchmarks/footage_hazards.py [--out DIR] [--gaits bound,trot,pronk]

Renders each gait (4 s, 30 fps, 320x240, static camera, the video tests' strides), rewrites it
with each hazard alone and with all of them, and prints the class, confidence and stride read.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import tempfile
from pathlib import Path

from maroesl_jax.video import analysis, footage
from maroesl_jax.evaluation import demo_clips as dc

STRIDES = {"trot": 2.8, "pace": 2.2, "bound": 2.5, "pronk": 2.1}
NONE = footage.Hazards(
    zoom=0.0, shake_px=0.0, blur_px=1, reflection=0.0, occluder=False, overlay="", jpeg_quality=100
)
ALONE = {
    "none": {},
    "zoom + shake": dict(zoom=0.12, shake_px=2.0),
    "zoom + hand sway": dict(zoom=0.12, shake_px=6.0, shake_smooth=5.0),
    "motion blur": dict(blur_px=5),
    "floor reflection": dict(reflection=0.3),
    "occluding post": dict(occluder=True),
    "overlay + JPEG 40": dict(overlay="REC", jpeg_quality=40),
    "rider": dict(rider=True),
}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=None, help="keep the clips here (default: a temporary folder)")
    p.add_argument("--gaits", default="bound,trot,pronk")
    args = p.parse_args()
    out = Path(args.out or tempfile.mkdtemp(prefix="maroesl_hazards_"))
    out.mkdir(parents=True, exist_ok=True)
    rows = []
    for gait in args.gaits.split(","):
        clean = out / f"{gait}.mp4"
        if not clean.exists():
            dc.render_demo_clip(
                dc.demo_spec(gait, stride_hz=STRIDES[gait]),
                clean,
                render=dc.RenderConfig(seconds=4.0, fps=30.0),
                seed=len(gait),
            )
        cases = dict(ALONE, **{"all": dataclasses.asdict(footage.Hazards())})
        for name, kw in cases.items():
            path = out / f"{gait}_{name.replace(' ', '').replace('+', '_')}.mp4"
            footage.degrade(clean, path, dataclasses.replace(NONE, **kw))
            a = analysis.analyze_video(path)
            row = dict(
                gait=gait,
                hazard=name,
                read=a.gait,
                confidence=round(a.gait_confidence, 2),
                clear=a.gait_is_clear(),
                stride=round(a.stride_hz, 2),
                stride_truth=STRIDES[gait],
                subject=a.subject,
                camera_travels=a.camera_travels,
            )
            rows.append(row)
            print(json.dumps(row), flush=True)
    print(f"clips in {out}")


if __name__ == "__main__":
    main()
