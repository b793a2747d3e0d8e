"""The gait reader's logic on leg signals built from the gaits' phase offsets (no video)."""

import dataclasses
import math

import numpy as np
import pytest

from maroesl_jax.gait import GAIT_OFFSETS
from maroesl_jax.video import gait_read

FPS, STRIDE, SECONDS = 30.0, 2.5, 3.0


def _swing(phase):
    """A leg's vertical motion over its cycle: up in the first 40 %, down after (px/frame)."""
    p = np.mod(phase, 1.0)
    return np.where(p < 0.4, np.sin(math.pi * p / 0.4), 0.0)


def _cells(gait, near=1.0, far=0.5, noise=0.05, seed=0):
    """[T, 3, 6, 2] leg cells: rear columns 0-2 carry RL (near) and RR (far), front 3-5 FL and FR."""
    t = np.arange(int(SECONDS * FPS)) / FPS
    fl, fr, rl, rr = GAIT_OFFSETS[gait]
    ph = STRIDE * t
    front = near * _swing(ph + fl) + far * _swing(ph + fr)
    rear = near * _swing(ph + rl) + far * _swing(ph + rr)
    cells = np.zeros((len(t), 3, 6, 2))
    cells[:, :, :3, 1] = rear[:, None, None]
    cells[:, :, 3:, 1] = front[:, None, None]
    cells[:, :, :3, 0] = 0.5 * rear[:, None, None]
    cells[:, :, 3:, 0] = 0.5 * front[:, None, None]
    return cells + noise * np.random.default_rng(seed).standard_normal(cells.shape)


def _read(gait, body=None, **kw):
    cells = _cells(gait, **kw)
    vert, pitch = body or (None, None)
    ev = gait_read.leg_evidence(cells, FPS, vert, pitch, body_px=100.0, body_seen=body is not None)
    probs, strides = gait_read.classify(ev)
    best = max(probs, key=probs.get)
    return best, probs, strides[best], ev


def _body(kind):
    t = np.arange(int(SECONDS * FPS)) / FPS
    w = 2 * math.pi * STRIDE
    level = 0.02 * np.cos(2 * w * t)
    if kind == "fly":  # a 0.15 body-length rise once per stride (velocity, px/frame)
        return 15 * w / FPS / 2 * np.cos(w * t), level
    if kind == "pitch":
        return level, 8 * w / FPS / 2 * np.cos(w * t)
    return level, 0.1 * level


@pytest.mark.parametrize(
    "gait,body", [("pronk", "fly"), ("bound", "pitch"), ("pace", "level"), ("trot", "level")]
)
def test_each_gait_reads_as_itself_with_its_stride(gait, body):
    best, probs, stride, ev = _read(gait, body=_body(body))
    assert best == gait, (probs, ev)
    assert stride == pytest.approx(STRIDE, rel=0.05)


def test_near_and_far_alike_halves_the_dominant_frequency_but_not_the_stride():
    # Identical near and far legs (our renders): a trot repeats its pattern every half stride.
    best, probs, stride, ev = _read("trot", body=_body("level"), near=1.0, far=1.0)
    assert ev.dominant_hz == pytest.approx(2 * STRIDE, rel=0.05) and ev.half_gain < gait_read.HALF_GAIN
    best_pace, *_ = _read("pace", body=_body("level"), near=1.0, far=1.0)
    assert {best, best_pace} <= {"trot", "pace"}


def test_noise_is_not_a_gait():
    cells = np.random.default_rng(1).standard_normal((90, 3, 6, 2))
    ev = gait_read.leg_evidence(cells, FPS, None, None, body_px=100.0, body_seen=False)
    assert ev.periodic < gait_read.PERIODIC_MIN


def test_a_hidden_body_makes_together_or_alternating_unsure():
    # A tracking camera hides flight and pitch: a pronk's legs alone also fit a pace.
    _, probs, _, _ = _read("pronk")
    assert max(probs.values()) < 0.6


def _feet(gait):
    """[T, 2] front and rear near feet heights (a side view's lowest points), from the offsets."""
    t = np.arange(int(SECONDS * FPS)) / FPS
    fl, _, rl, _ = GAIT_OFFSETS[gait]
    return 5.0 * np.stack([_swing(STRIDE * t + fl), _swing(STRIDE * t + rl)], 1)  # a bump per swing


@pytest.mark.parametrize("gait,pitched", [("trot", False), ("pace", False), ("bound", True), ("pronk", True)])
def test_where_only_the_pitch_shows_the_feet_and_the_pitch_read_the_gait(gait, pitched):
    # A camera that follows the subject over a plain floor (IsaacGym renders): the rise is hidden,
    # the far legs barely show, and the flow's leg cells share a motion at the stride (a shadow
    # reaching across the box moves with one leg); the feet and the pitch show.
    cells = _cells(gait, far=0.1, noise=0.3, seed=3)
    t = np.arange(len(cells)) / FPS
    cells[..., 1] += 2.0 * _swing(STRIDE * t)[:, None, None]
    level, pitch = _body("pitch" if pitched else "level")
    kw = dict(body_px=100.0, body_seen=False, pitch_seen=True)
    ev = gait_read.leg_evidence(cells, FPS, level, pitch, feet=_feet(gait), **kw)
    probs, _ = gait_read.classify(ev)
    assert ev.feet_share > gait_read.FEET_SHARE[1] and ev.pitch_seen
    assert max(probs, key=probs.get) == gait, (probs, ev)
    if gait in ("trot", "bound"):  # mixed cells read front and rear in phase; the feet do not
        alone = gait_read.leg_evidence(cells, FPS, level, pitch, **kw)
        assert alone.in_phase_fd > 0.5 and ev.in_phase_fd < -0.9


def test_a_rise_that_shows_still_counts_where_only_the_pitch_is_sure_to():
    # A pronk on the spot before a still camera, on a plain floor: it flies, level.
    ev = gait_read.LegEvidence(2.5, 0.3, 0.0, 0.95, 0.9, 0.15, 0.01, False, 0.3, 0.0, float("nan"), True)
    probs, _ = gait_read.classify(ev)
    assert max(probs, key=probs.get) == "pronk", probs


def test_the_evidence_in_words_says_what_the_reading_rests_on():
    from maroesl_jax.video import gait_read as G

    bound = dict(
        dominant_hz=3.3, half_gain=0.0, in_phase_fd=-0.7, vertical_bl=0.02, pitch_bl=0.11, body_seen=True
    )
    text = " | ".join(G.describe(bound))
    assert "out of phase (-0.70: bound or trot)" in text and "pitch 0.110 body lengths (pitches" in text
    assert "rise 0.020 body lengths (level" in text and "camera moves" not in text
    tracked = dict(bound, in_phase_fd=0.6, body_seen=False, vertical_bl=None)
    text = " | ".join(G.describe(tracked))
    assert "in phase (+0.60: pronk or pace)" in text and "take turns" not in text
    assert "rise unknown" in text and "camera moves or follows the body" in text
    # near and far legs taking turns: the legs repeat twice a stride, and the stride's phase decides
    trot = dict(bound, half_gain=0.2, in_phase_fd=0.9, in_phase_half=-0.8)
    text = " | ".join(G.describe(trot))
    assert "take turns" in text and "at each repeat: in phase (+0.90: trot or pace)" in text
    assert "over a stride: out of phase (-0.80: trot)" in text and "bound or trot" not in text
    walk = dict(trot, in_phase_fd=-0.9)
    assert "out of phase (-0.90: walk)" in " | ".join(G.describe(walk))
    # a plain floor under a camera that may follow: the feet and the pitch are read
    plain = dict(tracked, feet_share=0.7, pitch_seen=True)
    text = " | ".join(G.describe(plain))
    assert "read from the feet's rise on a plain floor (the stride explains 0.70" in text
    assert "its rise is hidden, its pitch is read" in text and "uncertain" not in text
    assert "partly from the feet" in " | ".join(G.describe(dict(plain, feet_share=0.4)))
    assert "feet" not in " | ".join(G.describe(dict(plain, feet_share=0.1)))
    assert G.describe({}) == ["no periodic leg motion found"]


def test_learn_stop_message_names_the_runners_up_and_the_right_reason():
    import types

    from maroesl_jax.video.analysis import unclear_gait_message

    probs = dict(bound=0.50, pronk=0.35, pace=0.10, trot=0.04, walk=0.01)
    low = types.SimpleNamespace(
        gait="bound",
        gait_confidence=0.50,
        gait_probabilities=probs,
        camera_travels=False,
        body_seen=lambda: True,
    )
    msg = unclear_gait_message(low)
    assert "reads 'bound' with confidence 0.50 (then pronk 0.35, pace 0.10)" in msg
    assert "below the 0.60 needed" in msg and "--gait GAIT" in msg and "trot 0.04" not in msg
    travels = types.SimpleNamespace(
        gait="pronk",
        gait_confidence=0.66,
        gait_probabilities={"pronk": 0.66, "bound": 0.3},
        camera_travels=True,
        body_seen=lambda: False,
    )
    msg = unclear_gait_message(travels)
    assert "camera travels" in msg and "below the" not in msg
    unseen = types.SimpleNamespace(**dict(vars(travels), camera_travels=False))
    msg = unclear_gait_message(unseen)
    assert "were not seen" in msg and "camera travels" not in msg and "below the" not in msg


def test_a_reading_is_clear_only_where_a_still_camera_showed_the_body():
    from maroesl_jax.gait import GaitSpec
    from maroesl_jax.video.analysis import VideoAnalysis

    base = VideoAnalysis(
        path="clip.mp4",
        gait_spec=GaitSpec.for_gait("bound"),
        gait="bound",
        gait_confidence=0.8,
        gait_probabilities={"bound": 0.8, "trot": 0.2},
        gait_from_hint=False,
        stride_hz=3.0,
        stride_confidence=0.3,
        speed_body_lengths_per_s=1.0,
        direction="left_to_right",
        frames_motion=(),
        frames_uniform=(),
        motion_scores=(),
        selection_reasons=(),
        n_frames=90,
        fps=30.0,
        n_corrupt=0,
        duration_s=3.0,
        camera_moving_fraction=0.0,
        evidence={"body_seen": True},
        frame_size=(320, 240),
    )
    assert base.gait_is_clear()
    unseen = dataclasses.replace(base, evidence={"body_seen": False})
    assert not unseen.gait_is_clear() and not dataclasses.replace(base, evidence={}).gait_is_clear()
    assert dataclasses.replace(unseen, gait_from_hint=True).gait_is_clear()  # --gait skips the question
    assert not dataclasses.replace(base, gait_confidence=0.5).gait_is_clear()
