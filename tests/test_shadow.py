"""Cast shadows on a plain floor (video.shadow): the subject's box without its shadow, the
feet's heights, and no shadow test on a textured floor. Synthetic frames: a lavender floor, a
black body with two legs, and a grey-lavender shadow beside them."""

import numpy as np

from maroesl_jax.video import shadow

FLOOR = np.array([192, 175, 176], np.float32)  # BGR


def _frames(n=24, textured=False, seed=0, robot=(20, 20, 20)):
    rng = np.random.default_rng(seed)
    h, w = 120, 200
    frames = np.empty((n, h, w, 3), np.uint8)
    lift = np.zeros((n, 2))
    for k in range(n):
        f = np.tile(FLOOR, (h, w, 1)) + rng.normal(0, 2, (h, w, 3))
        if textured:
            f += rng.uniform(-60, 60, (h, w, 1))
        f[:30] = 5  # a black sky above the floor
        f[70:95, 20:90] = FLOOR * 0.45  # the shadow: the floor, darker, left of the robot
        # The robot: a black trunk and two legs whose feet rise in turn (a trot's near legs).
        f[40:55, 90:170] = robot
        for j, x in enumerate((100, 155)):
            up = int(round(6 * max(0.0, np.sin(2 * np.pi * (k / 12 + 0.5 * j)))))
            lift[k, j] = up
            f[55 : 90 - up, x : x + 6] = robot
        frames[k] = np.clip(f, 0, 255)
    return frames, lift


def test_the_box_loses_the_shadow_and_the_feet_rise_in_turn():
    frames, lift = _frames()
    flow_boxes = np.tile([15.0, 35.0, 175.0, 96.0], (len(frames) - 1, 1))  # shadow included
    boxes, feet = shadow.on_plain_floor(frames, flow_boxes)
    assert abs(np.median(boxes[:, 0]) - 90) <= 3 and abs(np.median(boxes[:, 2]) - 170) <= 3
    assert abs(np.median(boxes[:, 3]) - 90) <= 2  # the feet, not the shadow's bottom (95)
    # feet: right (x 155) and left (x 100) lowest points, px up, per pair (frame k + 1).
    assert np.isfinite(feet).all()
    for j in (0, 1):
        rise = feet[:, j] - feet[:, j].min()
        assert np.corrcoef(rise, lift[1:, 1 - j])[0, 1] > 0.95


def test_a_textured_floor_has_no_shadow_test():
    frames, _ = _frames(textured=True)
    assert shadow.floor_colour(frames) is None
    assert shadow.on_plain_floor(frames, np.tile([15.0, 35.0, 175.0, 96.0], (len(frames) - 1, 1))) is None


def test_a_shadow_is_the_floor_darker_and_a_black_leg_is_not():
    frames, _ = _frames(n=3)
    floor = shadow.floor_colour(frames)
    assert np.allclose(floor, FLOOR, atol=3)
    mask = shadow.subject_mask(frames[1], floor)
    assert not mask[75:90, 25:85].any()  # shadow
    assert mask[42:53, 95:165].mean() > 0.9  # trunk
    assert not mask[:30].any()  # the sky above the floor's top says nothing


def test_a_robot_of_the_floors_own_colour_keeps_the_flows_boxes():
    # Grey-lavender like a shadow: the mask is empty, and nothing is narrowed to nothing.
    frames, _ = _frames(robot=tuple(float(v) for v in FLOOR * 0.5))
    assert shadow.floor_colour(frames) is not None
    assert shadow.on_plain_floor(frames, np.tile([15.0, 35.0, 175.0, 96.0], (len(frames) - 1, 1))) is None
