"""Motion scores, camera compensation, motion-aware vs uniform selection, grids and Fig. 3."""

import cv2
import numpy as np
import pytest

from maroesl_jax.video import flow, grid, selection
from video_fixtures import clip, moving_square_frames


# --- selection rules on synthetic scores ---------------------------------------------------


def test_uniform_indices_are_segment_centres():
    idx = selection.uniform_indices(100, 10)
    assert idx.tolist() == [5, 15, 25, 35, 45, 55, 65, 75, 85, 95]
    sds = selection.uniform_indices(300, selection.SDS_NUM_FRAMES)
    assert len(sds) == 64 and np.all(np.diff(sds) > 0) and sds[-1] < 300
    with pytest.raises(ValueError, match="cannot select K=12 frames from a clip of 10"):
        selection.uniform_indices(10, 12)


def test_frame_scores_average_adjacent_pairs():
    s = selection.frame_scores_from_pairs(np.array([1.0, 3.0, 5.0]))
    assert s.tolist() == [1.0, 2.0, 4.0, 5.0]


def test_burst_cannot_take_every_slot_and_gaps_are_filled():
    n, k = 200, 8
    scores = np.full(n, 0.1)
    scores[40:60] = np.linspace(5, 6, 20)  # one burst of motion
    cfg = selection.SelectionConfig(min_spacing=0.5, max_gap=0.2)
    sel = selection.select_motion_frames(scores, k, cfg)
    idx = sel.indices
    assert len(idx) == k and np.all(np.diff(idx) > 0)
    in_burst = [i for i in idx if 40 <= i < 60]
    assert 1 <= len(in_burst) <= 2, idx  # spacing n/(2K) = 12 frames
    assert np.all(np.diff(in_burst) >= int(0.5 * n / k))
    assert "gap_fill" in sel.reasons and "motion" in sel.reasons
    edges = np.concatenate([[0], idx, [n - 1]])
    max_gap = max(int(np.ceil(0.2 * n)), int(np.ceil(1.5 * n / k)))
    assert np.diff(edges).max() <= max_gap, idx
    for i, r in zip(idx, sel.reasons):
        assert (r == "motion") == (40 <= i < 60)
    assert np.allclose(sel.scores, scores[idx])


def test_plain_rule_is_top_k_with_spacing():
    rng = np.random.default_rng(1)
    scores = rng.random(120)
    cfg = selection.SelectionConfig(min_spacing=0.5, max_gap=1.0, diversity=0.0)
    sel = selection.select_motion_frames(scores, 10, cfg)
    spacing = int(0.5 * 120 / 10)
    expected = []
    for i in np.argsort(-scores, kind="stable"):
        if all(abs(int(i) - j) >= spacing for j in expected):
            expected.append(int(i))
        if len(expected) == 10:
            break
    assert sel.indices.tolist() == sorted(expected)
    assert set(sel.reasons) == {"motion"}


def test_selection_edge_cases():
    s = selection.select_motion_frames(np.arange(5.0), 5)
    assert s.indices.tolist() == [0, 1, 2, 3, 4]
    assert selection.select_motion_frames(np.ones(30), 1).indices.shape == (1,)
    with pytest.raises(ValueError, match="NaN"):
        selection.select_motion_frames(np.array([1.0, np.nan, 2.0]), 2)
    with pytest.raises(ValueError):
        selection.SelectionConfig(max_gap=0.0)


# --- motion score and camera compensation ---------------------------------------------------


def _gray(frames):
    return np.stack([cv2.cvtColor(f, cv2.COLOR_BGR2GRAY) for f in frames])


def test_score_is_mean_flow_norm():
    f = np.zeros((4, 5, 2), np.float32)
    f[..., 0], f[..., 1] = 3.0, 4.0
    f[0, 0] = 0.0
    assert flow.motion_score(f) == pytest.approx(5.0 * 19 / 20)


def test_static_camera_score_is_unchanged_by_compensation():
    g = _gray(moving_square_frames(20))
    comp = flow.summarize_flow(g, camera=flow.CameraMotionConfig("median"))
    none = flow.summarize_flow(g, camera=flow.CameraMotionConfig("none"))
    affine = flow.summarize_flow(g, camera=flow.CameraMotionConfig("affine"))
    similarity = flow.summarize_flow(g)
    assert (
        not comp.camera_moving.any() and not affine.camera_moving.any() and not similarity.camera_moving.any()
    )
    assert np.array_equal(comp.pair_scores, none.pair_scores)
    assert np.array_equal(affine.pair_scores, none.pair_scores)
    assert np.array_equal(similarity.pair_scores, none.pair_scores)
    assert np.array_equal(comp.pair_scores, comp.raw_scores)


def _panned(frames, shift_per_frame):
    """Simulate a pan: translate every frame by a growing horizontal offset (wrapping)."""
    return [np.roll(f, int(round(i * shift_per_frame)), axis=1) for i, f in enumerate(frames)]


@pytest.mark.parametrize("method", ["median", "affine", "similarity"])
def test_pan_is_subtracted_before_scoring(method):
    base = moving_square_frames(20, size=(200, 120), step=2.0)
    still = flow.summarize_flow(_gray(base), camera=flow.CameraMotionConfig(method))
    panned = flow.summarize_flow(_gray(_panned(base, -4.0)), camera=flow.CameraMotionConfig(method))
    assert panned.camera_moving.all()
    assert np.allclose(panned.camera_shift[:, 0], -4.0, atol=0.3)
    raw, comp, ref = panned.raw_scores.mean(), panned.pair_scores.mean(), still.pair_scores.mean()
    assert raw > 5 * ref  # without compensation the pan swamps the score
    assert comp == pytest.approx(ref, rel=0.5, abs=0.15)


# --- the bound clip: motion-aware covers both swings, uniform can miss one ------------------


def _covers(indices, swing_phase, feet):
    """Does any chosen frame show one of `feet` (indices into FL, FR, RL, RR) in mid-swing?"""
    for i in indices:
        for f in feet:
            p = swing_phase[i][f]
            if p is not None and 0.15 <= p <= 0.85:
                return True
    return False


def test_bound_motion_aware_covers_front_and_rear_swing():
    from maroesl_jax.video import analysis

    path, truth = clip("bound")
    k = 10
    n = truth["n_frames"]
    period = truth["fps"] / truth["gait_spec"]["stride_hz"]
    assert n / k == pytest.approx(period)  # the clip is built so uniform sampling aliases
    res = analysis.analyze_video(path, k=k)
    sw = truth["swing_phase"]
    front, rear = (0, 1), (2, 3)
    assert _covers(res.frames_motion, sw, front) and _covers(res.frames_motion, sw, rear), res.frames_motion
    uniform = selection.uniform_indices(n, k)
    assert list(res.frames_uniform) == uniform.tolist()
    # Every uniform frame sits at the same phase of its stride, so one end is never seen swinging.
    assert not (_covers(uniform, sw, front) and _covers(uniform, sw, rear)), uniform
    # Same swing-state in every uniform frame: the K uniform frames are one pose K times.
    states = {tuple(p is not None for p in sw[i]) for i in uniform}
    assert len(states) == 1


# --- images ---------------------------------------------------------------------------------


def test_grid_layout_and_labels():
    frames = np.stack(moving_square_frames(64))
    g = grid.make_grid(frames, labels=False)
    assert g.shape == (8 * 120 + 9 * 2, 8 * 160 + 9 * 2, 3)
    labelled = grid.make_grid(frames, labels=True)
    assert labelled.shape == g.shape and not np.array_equal(labelled, g)
    picked = grid.make_grid(frames, indices=[3, 9, 27], cols=3, tile_width=80)
    assert picked.shape == (60 + 4, 3 * 80 + 8, 3)
    with pytest.raises(ValueError):
        grid.make_grid([])


def test_comparison_figure(tmp_path):
    frames = np.stack(moving_square_frames(40))
    scores = np.abs(np.sin(np.arange(40) / 3.0))
    motion = selection.select_motion_frames(scores, 8)
    uniform = selection.uniform_indices(40, 8)
    img = grid.comparison_figure(frames, scores, motion.indices, uniform, motion.reasons, fps=30.0)
    assert img.ndim == 3 and img.shape[1] == 1280 and img.shape[0] > 300
    # The score curve, red motion markers and blue uniform markers are drawn.
    assert (np.abs(img.astype(int) - grid.MOTION_BGR).sum(-1) < 30).sum() > 20
    assert (np.abs(img.astype(int) - grid.UNIFORM_BGR).sum(-1) < 30).sum() > 20
    p = grid.save_png(tmp_path / "fig3.png", img)
    assert cv2.imread(str(p)).shape == img.shape
