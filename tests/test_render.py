import numpy as np
import pytest

from maroesl_jax.env.go2_model import load_mj_model


def test_rendered_clip_is_not_blank_and_changes(tmp_path):
    from maroesl_jax.env import render

    m = load_mj_model("full")
    T = 10
    qpos = np.tile(m.key_qpos[0], (T, 1))
    qpos[:, 0] = np.linspace(0.0, 0.3, T)  # base moves forward
    qpos[:, 8] = 0.9 + 0.4 * np.sin(np.linspace(0, 3, T))  # FL thigh swings
    try:
        frames = render.render_qpos(qpos, width=160, height=120, mj_model=m)
    except render.RenderError as e:
        pytest.skip(f"no GL context on this machine: {e}")
    assert frames.shape == (T, 120, 160, 3) and frames.dtype == np.uint8
    assert frames.std() > 10, "frames look blank"
    diffs = np.abs(np.diff(frames.astype(np.int16), axis=0)).mean(axis=(1, 2, 3))
    assert (diffs > 0.05).all(), "consecutive frames should differ as the robot moves"
    # Leg colours are visible: the red front-left leg shows up in the picture.
    red = (frames[..., 0] > 150) & (frames[..., 1] < 90) & (frames[..., 2] < 90)
    assert red.any()
    path = render.write_mp4(frames, tmp_path / "clip.mp4", fps=25)
    assert path.exists() and path.stat().st_size > 1000
