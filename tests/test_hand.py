"""The planner's hand model: finger profile with the fingertip chamfer, and its boxes."""

from __future__ import annotations

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.hand import (
    LEFT,
    LEFT_TIP,
    N_BOXES,
    PALM,
    RIGHT_TIP,
    finger_outer_y,
    finger_profile,
    hand_boxes,
)

SQUARE = {"hand.tip_chamfer_width": 0.0, "hand.tip_chamfer_height": 0.0}


def _inside_any(points, centers, half):
    return np.any(np.all(np.abs(points[:, None, :] - centers[None]) <= half[None] + 1e-12, axis=2), axis=1)


def test_profile_is_the_chamfered_pentagon():
    hand = Config().hand  # 8 mm thick, 60 mm long, chamfer 5 mm across x 10 mm up
    assert np.allclose(finger_profile(hand), [[0, 0], [0.003, 0], [0.008, -0.010], [0.008, -0.060],
                                              [0, -0.060]])
    assert np.allclose(finger_outer_y(hand, [0.0, -0.005, -0.010, -0.03]), [0.003, 0.0055, 0.008, 0.008])
    square = replace(Config(), **SQUARE).hand
    assert np.allclose(finger_profile(square), [[0, 0], [0.008, 0], [0.008, -0.060], [0, -0.060]])
    assert np.allclose(finger_outer_y(square, [0.0, -0.03]), 0.008)


def test_boxes_cover_the_chamfered_finger_and_leave_out_the_bevelled_corner():
    hand = Config().hand
    opening = 0.040
    c, h = hand_boxes(hand, opening)
    assert c.shape == h.shape == (1, N_BOXES, 3)
    # the tip box: z in [-5, 0] mm, from the inner face (20 mm) out to 5.5 mm thick
    assert np.allclose(c[0, LEFT_TIP] - h[0, LEFT_TIP], [-0.01, 0.020, -0.005])
    assert np.allclose(c[0, LEFT_TIP] + h[0, LEFT_TIP], [0.01, 0.0255, 0.0])
    assert np.allclose(c[0, RIGHT_TIP], c[0, LEFT_TIP] * [1, -1, 1])
    # the body box ends where the tip box starts
    assert np.isclose(c[0, LEFT, 2] + h[0, LEFT, 2], -0.005)
    # every point of the real (chamfered) finger lies in a box ...
    rng = np.random.default_rng(0)
    y, z = rng.uniform(0, hand.finger_thickness, 4000), rng.uniform(-hand.finger_length, 0, 4000)
    real = y <= finger_outer_y(hand, z)
    pts = np.stack([rng.uniform(-0.01, 0.01, 4000), opening / 2 + y, z], axis=1)
    assert _inside_any(pts[real], c[0], h[0]).all()
    # ... and the bevelled-away corner at the tip (1 mm up, 7 mm out) is in none of them
    corner = np.array([[0.0, opening / 2 + 0.007, -0.001]])
    assert not _inside_any(corner, c[0], h[0])[0]
    sc, sh = hand_boxes(replace(Config(), **SQUARE).hand, opening)
    assert _inside_any(corner, sc[0], sh[0])[0]  # a square finger fills it


def test_square_tip_box_is_a_slice_inside_the_finger_and_approach_stretches_the_body():
    hand = replace(Config(), **SQUARE).hand
    c, h = hand_boxes(hand, 0.04, approach=0.1)
    assert h[0, LEFT_TIP, 2] == 0.0 and _inside_any(c[0, LEFT_TIP][None], c[0, LEFT][None], h[0, LEFT][None])
    assert np.isclose(c[0, LEFT, 2] - h[0, LEFT, 2], -hand.finger_length - 0.1)
    assert np.isclose(c[0, PALM, 2] - h[0, PALM, 2], -hand.finger_length - hand.palm_size[2] - 0.1)


@pytest.mark.parametrize(("w", "hgt", "match"), [(0.008, 0.01, "finger_thickness"), (0.005, 0.0, "both"),
                                                (0.0, 0.01, "both"), (0.005, 0.07, "finger_length")])
def test_bad_chamfer_is_a_config_error(w, hgt, match):
    from binpick.errors import ConfigError

    with pytest.raises(ConfigError, match=match):
        replace(Config(), **{"hand.tip_chamfer_width": w, "hand.tip_chamfer_height": hgt})
