"""The parallel hand's collision boxes and finger profile in the tool (TCP) frame: the one place of the
hand's geometry, below both the grasping modules and the robot's collision model (and the simulated
hand).

TCP frame (see :class:`binpick.types.GraspCommand`): origin midway between the fingertips, z the
approach direction (palm towards fingertips), y the closing direction, x = y cross z. At opening
``theta`` the inner finger faces lie at ``y = +-theta/2``; each finger occupies
``x in [-w/2, w/2]``, ``|y| in [theta/2, theta/2 + t]``, ``z in [-L, 0]`` (w = finger_width,
t = finger_thickness, L = finger_length); the palm box sits behind the fingers,
``z in [-L - palm_z, -L]``, centred in x and y.

::

        palm  +-----------------------+   z = -L - palm_z
              |                       |
              +--+-----------------+--+   z = -L
                 |#|             |#|
          finger |#|   <- y ->   |#| finger
                 |#|             |#|
                 +-+      o      +-+      z = 0 (fingertips; o = TCP)
                 |<-- theta -->|
                         | z (approach) points down the page

**Fingertip chamfer** (``tip_chamfer_width`` c_w across y, ``tip_chamfer_height`` c_h up z): the
outer face of each finger is bevelled near the tip, so a finger's cross-section (y outwards from
its inner face, z along the approach) is the convex pentagon of :func:`finger_profile`: the flat
inner face, a flat tip ``t - c_w`` wide, a steep slope up to the full thickness ``t`` at
``z = -c_h``, then the outer face. The simulated hand (``binpick.sim.cell``) uses that exact
shape; the swept-volume feature uses it exactly (:func:`finger_outer_y`); the box models of the
penalty, the bin pruning, the grasp database and the robot's collision model cover it with two
boxes per finger (a two-step staircase, conservative by at most ``c_w / 2``)::

        finger, seen along x     inner face at y = 0
              |#########|        z = -L
              |#########|
              |#########|  <- upper box: full thickness t, z in [-L, -c_h/2]
              |#########/        z = -c_h: the slope starts
              |########/   <- tip box: thickness t - c_w/2, z in [-c_h/2, 0]
              |######/           (covers the slope's upper half by the staircase step)
              +-----+            z = 0: flat tip, t - c_w wide
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from binpick.config import HandConfig
from binpick.geometry import FloatArray

#: index of each box in :func:`hand_boxes`: finger bodies, palm, then the fingertip boxes
LEFT, RIGHT, PALM, LEFT_TIP, RIGHT_TIP = 0, 1, 2, 3, 4
#: number of boxes in :func:`hand_boxes`
N_BOXES = 5
#: m: the opening a closed hand (a push) is checked with: the collision model needs a positive one
CLOSED_OPENING = 1e-4
#: boxes per side (LEFT/RIGHT finger body and tip), for consumers that treat fingers apart
FINGER_BOXES = {"left": (LEFT, LEFT_TIP), "right": (RIGHT, RIGHT_TIP)}

_CORNER_SIGNS = np.array(
    [[sx, sy, sz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64
)


def finger_profile(hand: HandConfig) -> FloatArray:
    """A finger's cross-section ``(K, 2)`` as ``(y, z)`` vertices, m, convex, counter-clockwise.

    ``y`` runs outwards from the finger's inner face (0) to its outer face (``finger_thickness``),
    ``z`` along the approach with the fingertip at 0 and the palm end at ``-finger_length``. With
    a chamfer the polygon is the pentagon (0, 0), (t - c_w, 0), (t, -c_h), (t, -L), (0, -L);
    without one (c_w = 0) the rectangle (0, 0), (t, 0), (t, -L), (0, -L).
    """
    t, L = hand.finger_thickness, hand.finger_length
    cw, ch = hand.tip_chamfer_width, hand.tip_chamfer_height
    if cw <= 0 or ch <= 0:
        return np.array([[0.0, 0.0], [t, 0.0], [t, -L], [0.0, -L]])
    pts = [[0.0, 0.0], [t - cw, 0.0], [t, -ch]]
    if ch < L:
        pts.append([t, -L])
    pts.append([0.0, -L])
    return np.array(pts, dtype=np.float64)


def finger_outer_y(hand: HandConfig, z: ArrayLike) -> FloatArray:
    """The finger's thickness (outer face's distance from the inner face, m) at heights ``z`` (m,
    TCP frame, 0 = fingertip, negative towards the palm): ``t`` above the chamfer, falling
    linearly to ``t - c_w`` at the tip. Heights outside ``[-L, 0]`` get the end values."""
    zz = np.asarray(z, dtype=np.float64)
    t = hand.finger_thickness
    cw, ch = hand.tip_chamfer_width, hand.tip_chamfer_height
    if cw <= 0 or ch <= 0:
        return np.full(zz.shape, t)
    frac = np.clip(-zz / ch, 0.0, 1.0)
    return t - cw * (1.0 - frac)


def hand_boxes(
    hand: HandConfig, opening: ArrayLike, approach: float = 0.0, margin: float = 0.0
) -> tuple[FloatArray, FloatArray]:
    """Boxes of the two fingers and the palm at ``opening`` (N,) m, in the TCP frame.

    approach: also cover the travel from the approach pose (``approach`` m back along -z) to
        the preshape pose: each box is stretched along -z by this much (the exact swept volume
        of a box translated along one of its own axes).
    margin: every half extent grows by this (m).
    Returns ``centers (N, 5, 3)`` and ``half_extents (N, 5, 3)``, boxes ordered LEFT (+y finger
    body), RIGHT (-y), PALM, LEFT_TIP, RIGHT_TIP; the boxes are axis-aligned in the TCP frame.
    The finger body spans ``z in [-L - approach, -c_h / 2]`` at full thickness and the tip box
    ``z in [-c_h / 2, 0]`` at the chamfer's thickness halfway up (see the module docstring); the
    tip box needs no stretching, the body box covers the tip's earlier positions. Without a
    chamfer the tip box is the flat slice ``z = 0`` of the finger (inside the body box).
    """
    th = np.atleast_1d(np.asarray(opening, dtype=np.float64))
    n = th.shape[0]
    w, t, L = hand.finger_width, hand.finger_thickness, hand.finger_length
    zs = -hand.tip_chamfer_height / 2  # where the body box ends and the tip box starts
    t_tip = float(finger_outer_y(hand, zs))
    px, py, pz = hand.palm_size
    a = float(approach)
    centers = np.zeros((n, N_BOXES, 3))
    half = np.zeros((n, N_BOXES, 3))
    flip = np.array([1.0, -1.0, 1.0])
    centers[:, LEFT] = np.stack([np.zeros(n), th / 2 + t / 2, np.full(n, (zs - L - a) / 2)], axis=1)
    centers[:, RIGHT] = centers[:, LEFT] * flip
    centers[:, PALM] = np.array([0.0, 0.0, -L - (pz + a) / 2])
    centers[:, LEFT_TIP] = np.stack([np.zeros(n), th / 2 + t_tip / 2, np.full(n, zs / 2)], axis=1)
    centers[:, RIGHT_TIP] = centers[:, LEFT_TIP] * flip
    half[:, LEFT] = half[:, RIGHT] = np.array([w / 2, t / 2, (L + a + zs) / 2])
    half[:, PALM] = np.array([px / 2, py / 2, (pz + a) / 2])
    half[:, LEFT_TIP] = half[:, RIGHT_TIP] = np.array([w / 2, t_tip / 2, -zs / 2])
    return centers, half + margin


def box_corners(centers: FloatArray, half: FloatArray) -> FloatArray:
    """Corners ``(..., 8, 3)`` of axis-aligned boxes given ``centers, half (..., 3)``."""
    return centers[..., None, :] + half[..., None, :] * _CORNER_SIGNS
