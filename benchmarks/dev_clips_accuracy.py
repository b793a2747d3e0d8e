"""Gait class and stride of `maroesl analyze` on the third-party dev clips against their truth.

  python benchmarks/dev_clips_accuracy.py [--clips ../shared/dev_clips] [--json OUT.json] [--timing]

Truth: tests/data/dev_clips_truth.json (annotated by frame stepping; stride_hz on the file's own
time base). Prints one line per clip, the confusion matrix, the stride error and the confidence
calibration (how often a class said with confidence c is right), and the time of each analysis.
--timing also times `analyze` on 10 s of 1080p video (a dev clip scaled up and looped: the cost
depends on pixels and frames, not on what they show).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from maroesl_jax.video import analysis
from maroesl_jax.video import io as vio

ROOT = Path(__file__).resolve().parents[1]
TRUTH = ROOT / "tests" / "data" / "dev_clips_truth.json"
CLASSES = ("trot", "pace", "bound", "pronk", "walk", "unknown")


def run(clip_dir: Path) -> list[dict]:
    rows = []
    for c in json.loads(TRUTH.read_text())["clips"]:
        t0 = time.perf_counter()
        row = dict(file=c["file"], truth=c["gait_seen"], stride_truth=c["stride_hz"])
        try:
            a = analysis.analyze_video(clip_dir / c["file"])
            row.update(
                gait=a.gait,
                confidence=round(a.gait_confidence, 3),
                stride=round(a.stride_hz, 3),
                speed_bl=a.speed_body_lengths_per_s,
                subject=a.subject,
                frames=list(a.subject_frames),
                clear=a.gait_is_clear(),
                evidence=a.evidence,
            )
        except vio.VideoError as e:
            row.update(gait="refused", confidence=0.0, stride=float("nan"), error=str(e)[-160:])
        row["seconds"] = round(time.perf_counter() - t0, 2)
        row["stride_error"] = (
            round(row["stride"] / row["stride_truth"] - 1, 3) if np.isfinite(row["stride"]) else None
        )
        rows.append(row)
    return rows


def report(rows: list[dict]) -> str:
    lines = [
        f"{'clip':24s} {'truth':6s} {'read':8s} {'conf':>5s} {'stride':>6s} {'truth':>6s} {'err':>6s} {'s':>5s}"
    ]
    for r in rows:
        err = "" if r["stride_error"] is None else f"{100 * r['stride_error']:+.0f}%"
        lines.append(
            f"{r['file']:24s} {r['truth']:6s} {r['gait']:8s} {r['confidence']:5.2f} {r['stride']:6.2f} "
            f"{r['stride_truth']:6.2f} {err:>6s} {r['seconds']:5.1f}"
        )
    right = sum(r["gait"] == r["truth"] for r in rows)
    near = sum(r["stride_error"] is not None and abs(r["stride_error"]) <= 0.15 for r in rows)
    lines.append(f"class right {right}/{len(rows)}; stride within 15 % {near}/{len(rows)}")
    said = sorted({r["gait"] for r in rows} | set(CLASSES) - {"walk"})
    lines.append("confusion (rows truth, columns read): " + " ".join(f"{g:>7s}" for g in said))
    for t in ("trot", "pace", "bound", "pronk"):
        lines.append(
            f"  {t:6s} "
            + " ".join(f"{sum(r['truth'] == t and r['gait'] == g for r in rows):7d}" for g in said)
        )
    for lo, hi in ((0.0, 0.5), (0.5, 0.7), (0.7, 0.9), (0.9, 1.01)):
        sel = [r for r in rows if lo <= r["confidence"] < hi and r["gait"] != "refused"]
        if sel:
            ok = sum(r["gait"] == r["truth"] for r in sel)
            lines.append(
                f"confidence {lo:.1f}-{min(hi, 1):.1f}: {ok}/{len(sel)} right "
                f"(mean confidence {np.mean([r['confidence'] for r in sel]):.2f})"
            )
    return "\n".join(lines)


def time_1080p(clip_dir: Path, seconds: float = 10.0) -> dict:
    import tempfile

    import cv2

    src = cv2.VideoCapture(str(clip_dir / "go1_isaac_trot.mp4"))
    fps = src.get(cv2.CAP_PROP_FPS) or 30.0
    frames = []
    while True:
        ok, f = src.read()
        if not ok:
            break
        frames.append(f)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "clip_1080p.mp4"
        out = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (1920, 1080))
        for k in range(int(seconds * fps)):
            out.write(cv2.resize(frames[k % len(frames)], (1920, 1080), interpolation=cv2.INTER_CUBIC))
        out.release()
        t0 = time.perf_counter()
        a = analysis.analyze_video(path)
        wall = time.perf_counter() - t0
    return dict(
        seconds_of_video=seconds,
        fps=round(fps, 3),
        size="1920x1080",
        analyze_s=round(wall, 2),
        gait=a.gait,
        stride=round(a.stride_hz, 3),
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--clips", default=str(ROOT.parent / "shared" / "dev_clips"))
    p.add_argument("--json", default=None)
    p.add_argument("--timing", action="store_true", help="also time analyze on 10 s of 1080p video")
    args = p.parse_args()
    rows = run(Path(args.clips))
    print(report(rows))
    if args.timing:
        print("1080p timing:", json.dumps(time_1080p(Path(args.clips))))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=1, default=float))


if __name__ == "__main__":
    main()
