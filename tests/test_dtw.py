"""DTW: exactness against a double loop, identity, symmetry, band, resampling, JAX version."""

import numpy as np
import pytest

from maroesl_jax.evaluation import dtw as D


@pytest.mark.parametrize(
    "n,m,band", [(20, 20, 0.1), (15, 27, 0.05), (31, 12, 0.2), (1, 6, 0.1), (25, 25, None)]
)
def test_vectorized_dtw_equals_double_loop(n, m, band):
    rng = np.random.default_rng(n * 100 + m)
    a, b = rng.normal(size=(n, 3)), rng.normal(size=(m, 3))
    assert D.dtw(a, b, band).distance == pytest.approx(D.dtw_reference(a, b, band), rel=1e-12)


def test_self_distance_is_zero_and_distance_is_symmetric():
    rng = np.random.default_rng(0)
    a = np.cumsum(rng.normal(size=(60, 4)), axis=0)
    b = np.cumsum(rng.normal(size=(45, 4)), axis=0)
    assert D.dtw(a, a, 0.1).distance == 0.0
    assert D.dtw(a, b, 0.1).distance == pytest.approx(D.dtw(b, a, 0.1).distance, rel=1e-12)
    assert D.dtw(a, b, 0.1).distance > 0.1


def test_warping_absorbs_tempo_but_band_limits_it():
    t = np.linspace(0, 4 * np.pi, 200)
    slow = np.sin(t)[:, None]
    warped = np.sin(t + 0.8 * np.sin(t / 4))[:, None]  # same shape, locally shifted in time
    wide, narrow = D.dtw(slow, warped, 0.2).distance, D.dtw(slow, warped, 0.002).distance
    assert wide < 0.02 < narrow
    # The diagonal is always allowed: DTW never exceeds the lock-step distance.
    lockstep = np.abs(slow - warped).mean()
    assert 0.5 * lockstep < narrow <= lockstep + 1e-12


def test_path_runs_corner_to_corner_with_unit_steps():
    rng = np.random.default_rng(1)
    r = D.dtw(rng.normal(size=(30, 2)), rng.normal(size=(22, 2)), 0.15, return_path=True)
    p = r.path
    assert tuple(p[0]) == (0, 0) and tuple(p[-1]) == (29, 21)
    steps = np.diff(p, axis=0)
    assert np.all((steps >= 0) & (steps <= 1)) and np.all(steps.sum(axis=1) >= 1)
    u, v = p[:, 0] / 29, p[:, 1] / 21
    assert np.all(np.abs(u - v) <= r.band + 1e-9)


def test_jax_dtw_matches_numpy():
    jax = pytest.importorskip("jax")
    rng = np.random.default_rng(2)
    a, b = rng.normal(size=(40, 5)), rng.normal(size=(33, 5))
    assert float(jax.jit(lambda x, y: D.dtw_jax(x, y, 0.1))(a, b)) == pytest.approx(
        D.dtw(a, b, 0.1).distance, rel=1e-5
    )
    assert float(D.dtw_jax(a, a, 0.1)) == 0.0


def test_resample_keeps_duration_and_interpolates():
    x = np.arange(11, dtype=float)[:, None]  # 10 intervals at 10 fps = 1 s
    y = D.resample(x, 10.0, 30.0)
    assert len(y) == 31 and y[-1, 0] == pytest.approx(10.0) and y[1, 0] == pytest.approx(1 / 3)
    assert len(D.resample(x, 10.0, 5.0)) == 6


def test_frame_rate_does_not_change_the_score():
    t50 = np.arange(0, 4, 1 / 50)
    t30 = np.arange(0, 4, 1 / 30)
    a = np.stack([np.sin(2 * np.pi * 2 * t50), np.cos(2 * np.pi * 2 * t50)], 1)
    b = np.stack([np.sin(2 * np.pi * 2 * t30), np.cos(2 * np.pi * 2 * t30)], 1)
    assert D.dtw_distance(a, b, fps_a=50, fps_b=30, band=0.1).distance < 0.01


def test_normalize_frames_removes_position_and_scale():
    rng = np.random.default_rng(3)
    pts = rng.normal(size=(10, 13, 2))
    moved = 3.0 * pts + np.array([100.0, -40.0])
    np.testing.assert_allclose(D.normalize_frames(moved), D.normalize_frames(pts), atol=1e-12)
    assert D.keypoint_dtw(pts, 30, moved, 30).distance == pytest.approx(0.0, abs=1e-12)


def test_joint_angle_cycles_score_with_the_same_function():
    t = np.arange(0, 3, 0.02)
    trot = np.stack([np.sin(2 * np.pi * 2.5 * t + o) for o in (0, np.pi, np.pi, 0)], 1)
    pace = np.stack([np.sin(2 * np.pi * 2.5 * t + o) for o in (0, np.pi, 0, np.pi)], 1)
    trot2 = np.stack([np.sin(2 * np.pi * 2.3 * t + o + 1.0) for o in (0, np.pi, np.pi, 0)], 1)
    same = D.dtw_distance(trot, trot2, band=0.15, standardize_features=True).distance
    other = D.dtw_distance(trot, pace, band=0.15, standardize_features=True).distance
    assert same < 0.5 * other


def test_nan_features_are_left_out():
    a = np.zeros((5, 3))
    b = np.zeros((5, 3))
    b[:, 2] = np.nan
    assert D.dtw(a, b).distance == 0.0


def test_bad_input_is_explained():
    with pytest.raises(ValueError, match="same features"):
        D.dtw(np.zeros((4, 2)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="band"):
        D.dtw(np.zeros((4, 2)), np.zeros((4, 2)), band=0.0)
    with pytest.raises(ValueError, match="both fps_a and fps_b"):
        D.dtw_distance(np.zeros((4, 2)), np.zeros((4, 2)), fps_a=30)
    with pytest.raises(ValueError, match=r"\[T, K, 2\]"):
        D.normalize_frames(np.zeros((4, 2)))


def test_dtw_bar_chart_and_thigh_plot(tmp_path):
    from maroesl_jax.env import constants as c
    from maroesl_jax.evaluation import plots as P

    img = P.plot_dtw_bars({"trot": 0.1, "pace": 0.2, "bound": float("nan")}, str(tmp_path / "bars.png"))
    assert (tmp_path / "bars.png").exists()
    bar = np.all(img == np.array(P.BAR_COLOURS[0], np.uint8), axis=-1)
    cols = np.flatnonzero(bar.any(axis=0))
    heights = [bar[:, c].sum() for c in (cols.min(), cols.max())]
    assert 1.8 < heights[1] / heights[0] < 2.2, "bar heights follow the values"
    grouped = P.plot_dtw_bars({"ours": {"trot": 0.1}, "baseline": {"trot": 0.3}})
    assert np.all(grouped == np.array(P.BAR_COLOURS[1], np.uint8), axis=-1).any()
    with pytest.raises(ValueError, match="empty"):
        P.plot_dtw_bars({})

    t = np.arange(400) * 0.02
    q = np.tile([0.0, 0.9, -1.8] * 4, (400, 1))
    q[:, 1] += 0.5 * np.sin(2 * np.pi * 2 * t)
    img = P.plot_thigh_joints(q, 0.02, str(tmp_path / "thigh.png"), start=50, window=300)
    r, g, b, _ = c.LEG_RGBA["FL"]
    red = (int(b * 255), int(g * 255), int(r * 255))  # BGR: the plot draws FL in its leg colour
    assert np.all(img == np.array(red, np.uint8), axis=-1).sum() > 500
    with pytest.raises(ValueError, match="does not fit"):
        P.plot_thigh_joints(q, 0.02, start=200, window=300)


def test_stable_window_skips_falls():
    from maroesl_jax.evaluation.plots import stable_window

    term = np.zeros(1000, bool)
    term[[120, 400]] = True
    assert stable_window(term, 300, skip=50) == 401
    assert stable_window(np.zeros(400, bool), 300, skip=50) == 50
    term[700] = True
    with pytest.raises(ValueError, match="no 300-step window"):
        stable_window(term, 300, skip=50)
