"""The `maroesl` command line on bad arguments: exit 2 and one message, never a traceback."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from maroesl_jax.cli import main

ROOT = Path(__file__).resolve().parents[1]
UNWRITABLE = "/sys/maroesl_test_out"  # even root cannot make a folder here


def _moving_square_clip(path: Path) -> Path:
    import cv2

    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (160, 120))
    for i in range(45):
        frame = np.zeros((120, 160, 3), np.uint8)
        cv2.rectangle(frame, (10 + 2 * i, 40), (40 + 2 * i, 80), (200, 180, 40), -1)
        writer.write(frame)
    writer.release()
    return path


@pytest.fixture
def a_file(tmp_path):
    path = tmp_path / "a_file"
    path.write_text("not a directory")
    return path


@pytest.mark.skipif(os.path.isdir(UNWRITABLE) or not os.path.isdir("/sys"), reason="needs a read-only /sys")
def test_demo_clips_into_an_unwritable_directory_is_a_message(capsys):
    assert main(["demo-clips", "--out", UNWRITABLE, "--gaits", "trot"]) == 2
    err = capsys.readouterr().err
    assert f"--out {UNWRITABLE} cannot be written" in err and "Traceback" not in err


@pytest.mark.parametrize("command", [["demo-clips", "--gaits", "trot"], ["export", "."]])
def test_an_out_that_is_a_file_is_a_message(command, a_file, capsys):
    assert main([*command, "--out", str(a_file)]) == 2
    assert f"--out {a_file} is an existing file, not a directory" in capsys.readouterr().err


def test_learn_into_an_out_that_is_a_file_is_refused_before_anything_runs(tmp_path, a_file):
    clip = _moving_square_clip(tmp_path / "clip.mp4")
    env = dict(os.environ, JAX_PLATFORMS="cpu")
    res = subprocess.run(
        [sys.executable, "-m", "maroesl_jax", "learn", str(clip), "--out", str(a_file), "--preset", "tiny"],
        cwd=ROOT,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 2, res.stderr[-2000:]
    assert "is an existing file, not a directory" in res.stderr and "Traceback" not in res.stderr
    assert "Errno" not in res.stderr and a_file.read_text() == "not a directory"


@pytest.mark.skipif(not os.path.isdir("/sys"), reason="needs a read-only /sys")
def test_analyze_figure_to_an_unwritable_path_is_a_message(tmp_path, capsys):
    clip = _moving_square_clip(tmp_path / "clip.mp4")
    assert main(["analyze", str(clip), "--k", "4", "--figure", "/sys/maroesl_figure.png"]) == 2
    err = capsys.readouterr().err
    assert "could not write /sys/maroesl_figure.png" in err and "--figure" in err


def test_analyze_of_a_still_clip_says_nothing_moves(tmp_path, capsys):
    """A clip of a still scene prints its analysis and exits 2 saying nothing moves, as learn stops."""
    import cv2

    path = tmp_path / "still.mp4"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30.0, (160, 120))
    frame = (np.random.default_rng(0).random((120, 160, 3)) * 255).astype(np.uint8)
    for _ in range(40):
        writer.write(frame)
    writer.release()
    assert main(["analyze", str(path), "--k", "4", "--figure", str(tmp_path / "fig.png")]) == 2
    out, err = capsys.readouterr()
    assert "gait:      unknown" in out and "shows no motion" in err and "Traceback" not in err
    assert main(["analyze", str(path), "--k", "4", "--json"]) == 2
    assert '"gait": "unknown"' in capsys.readouterr().out
    moving = _moving_square_clip(tmp_path / "clip.mp4")
    assert main(["analyze", str(moving), "--k", "4", "--figure", str(tmp_path / "fig2.png")]) == 0
    cv2.imwrite(str(tmp_path / "photo.png"), frame)
    assert main(["analyze", str(tmp_path / "photo.png")]) == 2
    assert "single frame (a still image?)" in capsys.readouterr().err


def test_version_and_help_texts(capsys):
    from maroesl_jax import __version__

    with pytest.raises(SystemExit) as e:
        main(["--version"])
    assert e.value.code == 0 and capsys.readouterr().out.strip() == f"maroesl {__version__}"
    with pytest.raises(SystemExit):
        main(["report", "--help"])
    assert "self-contained page" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        main(["demo-clips", "--help"])
    out = " ".join(capsys.readouterr().out.split())
    for default in (
        "(default 5.0)",
        "(default 30.0)",
        "(default 2.0)",
        "(default 0)",
        "(default trot,pace,bound,pronk)",
    ):
        assert default in out, default


def test_eval_of_a_video_file_says_it_is_a_file(tmp_path, capsys):
    video = _moving_square_clip(tmp_path / "clip.mp4")
    assert main(["eval", str(video)]) == 2
    err = capsys.readouterr().err
    assert f"{video} is a file" in err and "does not exist" not in err


@pytest.mark.parametrize("command", ["eval", "export"])
def test_eval_and_export_of_an_unfinished_run_say_it_is_unfinished(command, tmp_path, capsys):
    run = tmp_path / "run"
    for cid in ("p1r0-c00", "p1r0-c01"):  # a learn run stopped after phase 1: two policies, no summary.json
        (run / "phase1/round0/policies" / cid).mkdir(parents=True)
        (run / "phase1/round0/policies" / cid / "policy.json").write_text("{}")
    (run / "run.json").write_text("{}")
    assert main([command, str(run)]) == 2
    err = capsys.readouterr().err
    assert "has not finished, so it has no final policy" in err and "phase1/round0/policies/p1r0-c00" in err
    assert "several saved policies" not in err
