"""Gait metrics: classify synthetic contact sequences of every gait, with and without noise."""

import cv2
import numpy as np
import pytest

from maroesl_jax.gait import GAIT_NAMES, GaitSpec
from maroesl_jax.rewards.gait_metrics import (
    classify,
    contacts_from_spec,
    debounce,
    gait_match,
    gait_match_score,
    gait_metrics,
    gait_templates,
)
from maroesl_jax.rewards.plots import STANCE_BGR, plot_contact_pattern

DT = 0.02


def noisy_contacts(spec: GaitSpec, seconds: float, rng, flip_prob=0.02, jitter=0.03, drift=0.03):
    """Contacts of a spec with slow per-foot phase wander, per-step timing jitter, a slowly
    varying stride frequency and random single-sample flips."""
    t = np.arange(int(round(seconds / DT))) * DT
    wander = jitter * np.sin(2 * np.pi * t[:, None] / 3.7 + rng.uniform(0, 2 * np.pi, 4))
    step_jitter = rng.uniform(-jitter / 2, jitter / 2, (t.size, 4))
    clock = 0.17 + spec.stride_hz * (t + drift * np.sin(t / 2.0))[:, None]
    phase = np.mod(clock + np.asarray(spec.offsets) + wander + step_jitter, 1.0)
    contacts = phase < spec.duty
    return contacts ^ (rng.random(contacts.shape) < flip_prob)


@pytest.mark.parametrize("gait", GAIT_NAMES)
def test_exact_sequences_are_measured_exactly(gait):
    spec = GaitSpec.for_gait(gait)
    m = gait_metrics(contacts_from_spec(spec, 8.0, DT, phase0=0.37), DT)
    assert m.gait == gait and m.periodic and m.gait_distance < 0.06
    assert m.stride_hz == pytest.approx(spec.stride_hz, rel=0.03)
    np.testing.assert_allclose(m.duty, spec.duty, atol=0.02)
    for measured, target in zip(m.offsets_rel, spec.relative_offsets()):
        assert min(abs(measured - target), 1 - abs(measured - target)) < 0.03
    assert m.n_strides >= int(7 * spec.stride_hz) - 1
    assert m.phase_consistency > 0.98
    assert gait_match_score(m, spec) > 0.95
    match = gait_match(m, spec)
    assert match.class_match and match.phase_error < 0.03 and match.duty_error < 0.02


@pytest.mark.parametrize("gait", GAIT_NAMES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_noisy_jittered_sequences_within_tolerance(gait, seed):
    spec = GaitSpec.for_gait(gait)
    m = gait_metrics(noisy_contacts(spec, 10.0, np.random.default_rng(seed)), DT)
    assert m.gait == gait, m
    assert m.stride_hz == pytest.approx(spec.stride_hz, rel=0.08)
    np.testing.assert_allclose(m.duty, spec.duty, atol=0.06)
    match = gait_match(m, spec)
    assert match.phase_error < 0.06 and gait_match_score(m, spec) > 0.8


def test_other_gaits_score_low_against_a_spec():
    trot = GaitSpec.for_gait("trot")
    for other in ("pace", "bound", "pronk"):
        spec = GaitSpec.for_gait(other, stride_hz=trot.stride_hz, duty=trot.duty)
        m = gait_metrics(contacts_from_spec(spec, 6.0, DT), DT)
        assert m.gait == other
        assert gait_match_score(m, trot) < 0.5 and not gait_match(m, trot).class_match


def test_standing_and_random_contacts_are_unclassified():
    standing = gait_metrics(np.ones((300, 4), bool), DT)
    assert standing.gait == "unclassified" and not standing.periodic and standing.stride_hz == 0.0
    assert standing.duty == (1.0, 1.0, 1.0, 1.0) and standing.aerial_fraction == 0.0
    assert gait_match_score(standing, GaitSpec.for_gait("trot")) == 0.0
    chaos = gait_metrics(np.random.default_rng(0).random((500, 4)) < 0.5, DT, debounce_s=0.0)
    assert chaos.gait == "unclassified" and not chaos.periodic


def test_aerial_fraction_and_clearance():
    spec = GaitSpec.for_gait("pronk")  # duty 0.45: all four feet up 55 % of the time
    contacts = contacts_from_spec(spec, 6.0, DT)
    heights = np.where(contacts, 0.0, 0.07)
    m = gait_metrics(contacts, DT, foot_heights=heights)
    assert m.aerial_fraction == pytest.approx(1.0 - np.mean(m.duty), abs=1e-6)  # all feet in phase
    assert m.aerial_fraction == pytest.approx(0.55, abs=0.04)  # 25 samples per stride quantise the duty
    np.testing.assert_allclose(m.clearance, 0.07)
    with pytest.raises(ValueError, match="foot_heights"):
        gait_metrics(contacts, DT, foot_heights=heights[:, :3])


def test_debounce_removes_single_sample_flicker():
    c = np.zeros((20, 4), bool)
    c[5:15] = True
    noisy = c.copy()
    noisy[9, 0] = False  # a one-sample gap in stance
    noisy[2, 1] = True  # a one-sample blip in swing
    np.testing.assert_array_equal(debounce(noisy, 2), c)


def test_classify_templates_and_bad_input():
    for name, offsets in gait_templates().items():
        assert classify(offsets) == (name, 0.0)
    assert classify((0.25, 0.25, 0.25))[0] == "unclassified"
    with pytest.raises(ValueError, match=r"\[T, 4\]"):
        gait_metrics(np.zeros((10, 3)), DT)
    short = gait_metrics(contacts_from_spec(GaitSpec(), 0.5, DT), DT)  # shorter than discard_s: kept whole
    assert short.n_strides >= 0


def test_contact_plot_has_four_rows_of_blue_stance_blocks(tmp_path):
    spec = GaitSpec.for_gait("bound")
    contacts = contacts_from_spec(spec, 2.0, DT)
    path = tmp_path / "plots" / "bound.png"
    img = plot_contact_pattern(contacts, DT, str(path), title="bound")
    assert path.exists()
    assert cv2.imread(str(path)).shape == img.shape
    blue = np.all(img == np.array(STANCE_BGR, np.uint8), axis=-1)
    rows = [r for r in range(img.shape[0]) if blue[r].any()]
    bands = np.split(rows, np.flatnonzero(np.diff(rows) > 1) + 1)
    assert len(bands) == 4  # FL, FR, RL, RR
    # Each row's blue fraction is the duty factor; front feet together, hind feet together.
    fractions = [blue[int(np.mean(b))].mean() for b in bands]
    plot_w = img.shape[1] - 56 - 20
    np.testing.assert_allclose(np.array(fractions) * img.shape[1] / plot_w, spec.duty, atol=0.03)
    mid = [blue[int(np.mean(b))] for b in bands]
    np.testing.assert_array_equal(mid[0], mid[1])
    np.testing.assert_array_equal(mid[2], mid[3])
    assert not np.array_equal(mid[0], mid[2])
    with pytest.raises(ValueError):
        plot_contact_pattern(contacts[:, :2], DT)
