"""`maroesl analyze` on third-party footage: the dev clips in ../shared/dev_clips (a real Go1
filmed in a lab, IsaacGym renders with a tracking camera) against tests/data/dev_clips_truth.json.

Issue 22 asks for the right class on 12 of 14 and the stride within 15 % on 11 of 14; the
analysis reaches 12 and 12 (benchmarks/RESULTS.md, "Gait from third-party footage"). A clip it
cannot read must come out unclear (learn then asks for --gait) rather than as a confident wrong
gait.
"""

import json
from pathlib import Path

import pytest

from maroesl_jax.video import analysis

ROOT = Path(__file__).resolve().parents[1]
CLIPS = ROOT.parent / "shared" / "dev_clips"
TRUTH = json.loads((ROOT / "tests" / "data" / "dev_clips_truth.json").read_text())["clips"]

pytestmark = pytest.mark.skipif(
    not CLIPS.is_dir(), reason=f"no dev clips at {CLIPS} (../shared beside the repo)"
)


@pytest.fixture(scope="module")
def results():
    return {c["file"]: (analysis.analyze_video(CLIPS / c["file"]), c) for c in TRUTH}


def test_truth_covers_every_clip():
    labels = json.loads((CLIPS / "labels.json").read_text())["clips"]
    assert {c["file"] for c in labels} == {c["file"] for c in TRUTH}
    for c in TRUTH:
        assert c["stride_hz"] > 0 and c["gait_seen"] in ("trot", "pace", "bound", "pronk", "walk")


def test_every_clip_is_read(results):
    # Short phone clips and GIFs used to be refused as "too short" under a fixed 1 s rule.
    for name, (a, _) in results.items():
        assert a.subject != "none" and a.subject_frames[1] - a.subject_frames[0] >= 8, name


def test_stride_frequency(results):
    near = [n for n, (a, c) in results.items() if abs(a.stride_hz / c["stride_hz"] - 1) <= 0.15]
    assert len(near) >= 12, sorted(set(results) - set(near))


def test_gait_class(results):
    right = [n for n, (a, c) in results.items() if a.gait == c["gait_seen"]]
    assert len(right) >= 12, sorted(set(results) - set(right))


def test_a_clear_reading_is_right(results):
    # What learn would train without asking must be the clip's gait.
    clear = {n: (a.gait, c["gait_seen"]) for n, (a, c) in results.items() if a.gait_is_clear()}
    assert clear and all(g == t for g, t in clear.values()), clear


def test_tracking_camera_clips_are_followed(results):
    for name, (a, _) in results.items():
        if name.startswith("go1_isaac"):
            # The subject stays put: no background model; the floor is plain, so the flow's box is
            # narrowed to the robot without its shadows.
            assert a.subject == analysis.NARROWED
            assert abs(a.stride_hz / dict(results)[name][1]["stride_hz"] - 1) <= 0.15, name


def test_learn_stops_on_a_clip_it_reads_unclear_and_names_the_runners_up(results, tmp_path):
    # A user's first run on their own footage: what the analysis cannot read clearly is not
    # trained; the message says what it read and how to go on.
    import os
    import subprocess
    import sys

    unclear = sorted(n for n, (a, _) in results.items() if not a.gait_is_clear())
    if not unclear:
        pytest.skip("every dev clip reads clearly")
    name = unclear[0]
    a = results[name][0]
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    res = subprocess.run(
        [
            sys.executable,
            "-m",
            "maroesl_jax",
            "learn",
            str(CLIPS / name),
            "--preset",
            "tiny",
            "--out",
            str(tmp_path),
        ],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 2, res.stderr[-2000:]
    assert "nothing was trained" in res.stderr and "--gait GAIT" in res.stderr, res.stderr[-2000:]
    assert f"'{a.gait}'" in res.stderr or "no steady gait" in res.stderr, res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    assert not list((tmp_path / "stages").glob("*.json"))
