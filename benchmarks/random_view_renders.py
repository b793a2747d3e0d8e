"""The gait analysis on renders whose gait, view and scene are drawn at random: a stress test
beside the dev clips, closer to what people film than our fixed demo cameras.

  MUJOCO_GL=osmesa python benchmarks/random_view_renders.py --first 400 --count 60 \
      [--modes static,pan,pan,track] [--out DIR] [--jsonl OUT.jsonl] [--shard 0/2]

Clip i draws from seed 1000 + i: a gait (trot, pace, bound, pronk, walk in turn), stride and duty
factor within the gait's usual range, speed, camera (static; a pan from a fixed point; a tracking
shot from azimuth 35-145 deg), elevation, distance, shadows, frame rate, length, sky, floor tint,
how much the body pitches and rolls, and in about a third of the clips real-footage hazards
(video.footage: zoom, shake, blur, reflection, a post, an overlay, JPEG, a rider). The same i
gives the same clip under the same --modes (the draws after the camera depend on it), so a shard
of the range can run per core. Prints a line per clip and the
class and stride accuracy per camera mode (stride: within 15 % of the rendered one).
"""

from __future__ import annotations

import argparse
import collections
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from maroesl_jax.env.reference_motion import BodyMotionConfig
from maroesl_jax.evaluation import demo_clips as dc
from maroesl_jax.video import analysis, footage
from maroesl_jax.video import io as vio

GAITS = ("trot", "pace", "bound", "pronk", "walk")
# (stride Hz low, high, duty low, high) per gait: the range of legged robots' and dogs' gaits.
RANGES = {
    "trot": (1.6, 3.6, 0.40, 0.65),
    "pace": (1.6, 3.4, 0.40, 0.65),
    "bound": (1.8, 4.0, 0.30, 0.50),
    "pronk": (1.5, 3.5, 0.30, 0.50),
    "walk": (0.8, 1.8, 0.60, 0.80),
}


def _hazards(rng: np.random.Generator, seed: int) -> footage.Hazards:
    return footage.Hazards(
        zoom=float(rng.uniform(0, 0.12)),
        shake_px=float(rng.uniform(0, 2)),
        shake_smooth=float(rng.choice([0, 5])),
        blur_px=int(rng.choice([1, 3, 5])),
        reflection=float(rng.choice([0, 0, 0.3])),
        occluder=bool(rng.random() < 0.3),
        overlay=str(rng.choice(["", "REC"])),
        jpeg_quality=int(rng.choice([100, 60, 40])),
        rider=bool(rng.random() < 0.15),
        seed=seed,
    )


def sample_scene(i: int, modes: tuple[str, ...] = ("static", "pan", "track", "track")) -> dict:
    """The keyword arguments of dc.render_demo_clip for clip i, and its hazards (or None)."""
    rng = np.random.default_rng(1000 + i)
    gait = GAITS[i % len(GAITS)]
    lo, hi, dlo, dhi = RANGES[gait]
    stride, duty = float(rng.uniform(lo, hi)), float(rng.uniform(dlo, dhi))
    mode = str(rng.choice(list(modes)))
    azimuth = float(rng.uniform(35, 145)) if mode == "track" else 90.0
    elevation = float(rng.uniform(-20, -3))
    speed_scale = float(rng.uniform(0.7, 1.6)) if mode != "static" else float(rng.uniform(0.8, 1.2))
    speed = dc.demo_spec(gait).forward_speed * speed_scale
    shadows = bool(rng.random() < 0.5)
    fps = float(rng.choice([30.0, 30.0, 50.0]))
    seconds = float(rng.uniform(3.0, 4.5))
    sky = str(rng.choice(["texture", "model", "plain"]))
    sky = tuple(float(x) for x in rng.uniform(0.3, 0.9, 3)) if sky == "plain" else sky
    floor = tuple(float(x) for x in rng.uniform(0.2, 0.8, 3)) if rng.random() < 0.5 else None
    body = BodyMotionConfig(
        compression=float(rng.uniform(0.005, 0.03)),
        pitch_per_load=float(rng.uniform(0.04, 0.2)),
        roll_per_load=float(rng.uniform(0.02, 0.1)),
    )
    distance = None  # static: the camera frames the whole path
    if mode in ("track", "pan"):
        distance = float(rng.uniform(0.9, 1.5) if mode == "track" else rng.uniform(1.0, 1.6))
    camera = dc.CameraConfig(mode=mode, azimuth_deg=azimuth, elevation_deg=elevation, distance=distance)
    render = dc.RenderConfig(seconds=seconds, fps=fps, shadows=shadows, noise_std=float(rng.uniform(0.5, 4)))
    hazards = _hazards(rng, i) if rng.random() < 0.35 else None
    return dict(
        spec=dc.demo_spec(gait, stride_hz=stride, duty=duty, forward_speed=speed),
        camera=camera,
        render=render,
        backdrop=dc.Backdrop(sky=sky, floor_rgb=floor, texture_seed=i),
        body=body,
        seed=i,
        hazards=hazards,
    )


def render_and_read(i: int, out: Path, modes: tuple[str, ...], model, keep: bool) -> dict:
    """Render clip i into `out`, analyse it, and return what was drawn and what was read."""
    scene = sample_scene(i, modes)
    hazards = scene.pop("hazards")
    path = out / f"r{i:04d}.mp4"
    t0 = time.perf_counter()
    dc.render_demo_clip(path=path, model=model, **scene)
    if hazards is not None:
        footage.degrade(path, path.with_name(path.stem + "_hz.mp4"), hazards)
        path.with_name(path.stem + "_hz.mp4").replace(path)
    spec, cam = scene["spec"], scene["camera"]
    row = dict(
        clip=i,
        gait=spec.name,
        stride_hz=round(spec.stride_hz, 3),
        mode=cam.mode,
        azimuth=round(cam.azimuth_deg),
        elevation=round(cam.elevation_deg),
        shadows=scene["render"].shadows,
        hazards=hazards is not None,
        render_s=round(time.perf_counter() - t0, 1),
    )
    try:
        a = analysis.analyze_video(path)
        row.update(
            read=a.gait,
            confidence=round(a.gait_confidence, 3),
            stride_read=round(a.stride_hz, 3),
            clear=a.gait_is_clear(),
        )
    except vio.VideoError as e:
        row.update(read="refused", confidence=0.0, stride_read=None, error=str(e)[-120:])
    except Exception as e:  # a crash on one clip is a finding, not the end of the run
        row.update(read="crashed", confidence=0.0, stride_read=None, error=repr(e)[-200:])
    if not keep:
        path.unlink(missing_ok=True)
        path.with_suffix(".json").unlink(missing_ok=True)
    return row


def summary(rows: list[dict]) -> list[str]:
    """Per camera mode: clips, class right, stride within 15 %, and the reads that `learn` would
    train on without asking (gait_is_clear), with how many of those are wrong: the silent guesses
    that the refusal exists to prevent. Rows from before the clear flag count as unclear."""
    by = collections.defaultdict(lambda: [0, 0, 0, 0, 0])
    for r in rows:
        near = r["stride_read"] is not None and abs(r["stride_read"] / r["stride_hz"] - 1) <= 0.15
        right = r["read"] == r["gait"]
        clear = bool(r.get("clear"))
        for key in (r["mode"], "all"):
            for j, x in enumerate((1, right, near, clear, clear and not right)):
                by[key][j] += x
    lines = [f"{'camera':8s} {'clips':>5s} {'class':>6s} {'stride':>6s} {'clear':>6s} {'clear wrong':>11s}"]
    for key in ("static", "pan", "track", "all"):
        if key in by:
            n, right, near, clear, clear_wrong = by[key]
            lines.append(f"{key:8s} {n:5d} {right:6d} {near:6d} {clear:6d} {clear_wrong:11d}")
    wrong = collections.Counter((r["gait"], r["read"]) for r in rows if r["read"] != r["gait"])
    lines.append("wrong (truth -> read): " + ", ".join(f"{a}->{b} {n}" for (a, b), n in wrong.most_common()))
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--first", type=int, default=0)
    p.add_argument("--count", type=int, default=60)
    p.add_argument("--modes", default="static,pan,track,track", help="camera modes drawn from, with repeats")
    p.add_argument("--shard", default="0/1", help="K/N: this process takes clips first+K, first+K+N, ...")
    p.add_argument("--out", default=None, help="keep the clips here (default: a temporary folder)")
    p.add_argument("--jsonl", default=None, help="append one JSON line per clip")
    p.add_argument("--summary-of", nargs="*", default=None, help="only summarize these JSONL files")
    args = p.parse_args()
    if args.summary_of:
        rows = [
            json.loads(line) for f in args.summary_of for line in Path(f).read_text().splitlines() if line
        ]
        print("\n".join(summary(rows)))
        return
    from maroesl_jax.env import go2_model

    model = go2_model.load_mj_model(collision="full")
    modes = tuple(m.strip() for m in args.modes.split(","))
    k, n = (int(x) for x in args.shard.split("/"))
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(args.out or tmp)
        out.mkdir(parents=True, exist_ok=True)
        for i in range(args.first + k, args.first + args.count, n):
            row = render_and_read(i, out, modes, model, keep=args.out is not None)
            rows.append(row)
            print(json.dumps(row), flush=True)
            if args.jsonl:
                with open(args.jsonl, "a") as f:
                    f.write(json.dumps(row) + "\n")
    print("\n".join(summary(rows)))


if __name__ == "__main__":
    main()
