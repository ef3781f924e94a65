"""The push choice on hand-made scenes: away from a wall, toward free space, the part resting on the
target first, checked with the arm's feasibility with the fingers closed."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from binpick.config import Config
from binpick.grasping.push import choose_push, push_options, resting_on, wall_room
from binpick.hand import CLOSED_OPENING
from binpick.parts import get_part
from binpick.types import ObjectHypothesis

RECT = get_part("rect")  # 60 x 30 x 20 mm
CFG = Config()  # the tray: 0.30 x 0.24 m inside, walls at x = +-0.15, y = +-0.12


def hyp(x: float, y: float, z: float = 0.01, yaw: float = 0.0, segment: int = 0) -> ObjectHypothesis:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("z", yaw).as_matrix()
    T[:3, 3] = [x, y, z]
    return ObjectHypothesis("rect", T, 1.0, 0.001, segment=segment)


def cloud(hyps: list[ObjectHypothesis], n: int = 600) -> np.ndarray:
    """Surface points of the parts at their poses (what the merged cloud would hold)."""
    pts = []
    for k, h in enumerate(hyps):
        P = np.asarray(RECT.mesh.sample(n, seed=k), dtype=np.float64)
        pts.append(P @ h.T_world_obj[:3, :3].T + h.T_world_obj[:3, 3])
    return np.vstack(pts)


def anywhere(T, opening):
    return np.ones(len(T), dtype=bool)


def test_a_part_against_a_wall_is_pushed_away_from_it():
    h = hyp(0.15 - 0.030 - 0.002, 0.0)  # its +x end 2 mm from the +x wall
    choice = choose_push(0, [h], [RECT], cloud([h]), CFG, anywhere)
    assert choice is not None and choice.hypothesis == 0 and choice.why == "target"
    u = choice.command.direction
    assert u[0] < -0.7  # away from the wall, not along it
    start = choice.command.T_world_tcp[:3, 3]
    assert start[0] > h.T_world_obj[0, 3] + 0.030  # the fingers start between the part and the wall
    assert choice.command.T_world_tcp[2, 2] == pytest.approx(-1.0)  # straight down
    assert choice.command.T_world_tcp[:3, 1] == pytest.approx(u)  # the fingers' flat face pushes
    assert start[2] == pytest.approx(CFG.push.height_fraction * 0.020)
    # no direction tried goes toward the wall: the part cannot move there
    for o in push_options(RECT, h, cloud([h]), CFG):
        assert o.command.direction[0] <= 0.0 + 1e-9 and o.room >= CFG.push.min_room


def test_the_direction_avoids_neighbours_and_walls():
    """A part 20 mm from the -x wall: alone it is pushed off the wall (+x); with a row of neighbours
    just beyond it in +x, it goes along the wall instead, neither into them nor into the wall."""
    target = hyp(-0.10, 0.0)
    alone = choose_push(0, [target], [RECT], cloud([target]), CFG, anywhere)
    assert alone is not None and alone.command.direction[0] == pytest.approx(1.0)
    row = [hyp(-0.05, dy, segment=k + 1, yaw=np.pi / 2) for k, dy in enumerate((-0.03, 0.03))]
    hyps = [target, *row]
    choice = choose_push(0, hyps, [RECT] * 3, cloud(hyps), CFG, anywhere)
    assert choice is not None
    u = choice.command.direction
    assert abs(u[1]) == pytest.approx(1.0, abs=1e-6)  # along the wall: the free way
    assert choice.run >= CFG.push.distance  # nothing in its way


def test_the_part_resting_on_the_target_is_pushed_first():
    below = hyp(0.0, 0.0, segment=0)
    above = hyp(0.0, 0.01, z=0.030, yaw=0.3, segment=1)  # lies across it, 20 mm higher
    hyps = [below, above]
    assert resting_on(0, hyps, [RECT, RECT]) == 1 and resting_on(1, hyps, [RECT, RECT]) is None
    choice = choose_push(0, hyps, [RECT, RECT], cloud(hyps), CFG, anywhere)
    assert choice is not None and choice.hypothesis == 1 and choice.why == "resting on the target"
    assert choice.command.T_world_tcp[2, 3] > 0.020  # beside the upper part, above the lower one
    alone = choose_push(0, hyps, [RECT, RECT], cloud(hyps), CFG, anywhere, follow_resting=False)
    assert alone is not None and alone.hypothesis == 0


def test_feasibility_is_checked_with_the_hand_closed_and_none_when_nothing_passes():
    h = hyp(0.0, 0.0)
    seen = []

    def nothing(T, opening):
        seen.append((np.asarray(T).shape, np.asarray(opening).copy()))
        return np.zeros(len(T), dtype=bool)

    assert choose_push(0, [h], [RECT], cloud([h]), CFG, nothing) is None
    options = push_options(RECT, h, cloud([h]), CFG)
    drags = 2 * (1 + len(CFG.push.drag_tilts_deg))  # two faces, upright and each lean, at the centre
    assert len(options) == (2 + drags) * CFG.push.directions  # and two pushes per direction
    assert sum(shape[0] for shape, _ in seen) == 2 * len(options)  # each one's start and end, checked
    assert all(np.all(opening <= CLOSED_OPENING) for _, opening in seen)  # with the hand closed

    def only_minus_y(T, opening):  # the arm reaches only the pushes going -y
        ok = np.zeros(len(T), dtype=bool)
        for i in range(0, len(T), 2):
            u = T[i + 1, :3, 3] - T[i, :3, 3]
            ok[i:i + 2] = u[1] < -0.9 * np.linalg.norm(u)
        return ok

    choice = choose_push(0, [h], [RECT], cloud([h]), CFG, only_minus_y)
    assert choice is not None and choice.command.direction[1] == pytest.approx(-1.0)


@pytest.mark.parametrize(("x", "y"), [(0.118, 0.0), (0.0, 0.103), (0.118, 0.103)])
def test_with_the_arms_check_a_part_at_a_wall_is_dragged_off_it(x, y):
    """2 mm from a wall (or two, in a corner) the closed fingers cannot get behind the part: the
    arm's own check (IK and collisions, the policy's) refuses those pushes, and the part is dragged
    away from the walls, the fingertips pressed on its top. Without drags no push takes it off."""
    from binpick.config import replace
    from binpick.grasping.candidates import robot_feasibility
    from binpick.robot import shared_robot_model

    feasible = robot_feasibility(shared_robot_model(CFG), CFG.hand.approach_distance)
    h = hyp(x, y)
    choice = choose_push(0, [h], [RECT], cloud([h]), CFG, feasible)
    assert choice is not None and choice.mode == "drag"
    u = choice.command.direction
    assert np.sign(x) * u[0] <= 1e-9 and np.sign(y) * u[1] <= 1e-9 and (u[0] if x else u[1]) != 0.0
    start = choice.command.T_world_tcp[:3, 3]
    assert start[:2] == pytest.approx([x, y]) and start[2] == pytest.approx(0.020 - CFG.push.drag_press)
    no_drag = replace(CFG, **{"push.drag_press": 0.0})
    pushed = choose_push(0, [h], [RECT], cloud([h]), no_drag, feasible)
    toward_walls = np.array([np.sign(x), np.sign(y), 0.0]) / np.hypot(np.sign(x), np.sign(y))
    assert pushed is None or float(-pushed.command.direction @ toward_walls) < 0.5  # not off the walls


def test_in_a_deep_bins_corner_the_drag_leans_away_from_the_walls():
    """A rect in a corner of the deep tote, 2 mm from both walls: the upright hand's palm hits a wall
    wherever the fingertips reach its top; the drag leans (push.drag_tilts_deg), fingertips toward
    the corner, palm toward the bin's centre, and takes the part out of the corner."""
    from binpick.config import replace
    from binpick.grasping.candidates import robot_feasibility
    from binpick.robot import shared_robot_model

    deep = replace(CFG, **{"bin.preset": "deep"})
    x, y = deep.bin.inner_size[0] / 2 - 0.032, deep.bin.inner_size[1] / 2 - 0.017
    h = hyp(x, y)
    feasible = robot_feasibility(shared_robot_model(deep), deep.hand.approach_distance)
    choice = choose_push(0, [h], [RECT], cloud([h]), deep, feasible)
    assert choice is not None and choice.mode == "drag"
    u, z = choice.command.direction, choice.command.T_world_tcp[:3, 2]
    assert u[0] < 0 and u[1] < 0  # out of the corner
    assert min(abs(np.degrees(np.arccos(-z[2])) - t) for t in deep.push.drag_tilts_deg) < 1e-6
    assert z[:2] @ u[:2] < 0  # the fingertips reach back toward the corner: the palm leans away
    upright = replace(deep, **{"push.drag_tilts_deg": ()})
    assert choose_push(0, [h], [RECT], cloud([h]), upright, feasible) is None


def test_wall_room():
    V = np.array([[0.14, 0.0, 0.0], [0.10, 0.05, 0.0]])
    assert wall_room(V, np.array([1.0, 0, 0]), CFG.bin.inner_size) == pytest.approx(0.01)
    assert wall_room(V, np.array([0, 1.0, 0]), CFG.bin.inner_size) == pytest.approx(0.07)


def test_a_push_made_already_in_this_pick_is_not_repeated():
    """The part is still where it was after a push (it moved too little): the next push of the pick
    starts elsewhere or goes another way."""
    h = hyp(0.15 - 0.030 - 0.002, 0.0)
    first = choose_push(0, [h], [RECT], cloud([h]), CFG, anywhere)
    assert first is not None
    again = choose_push(0, [h], [RECT], cloud([h]), CFG, anywhere, avoid=[first.command])
    assert again is not None
    moved = np.linalg.norm(again.command.T_world_tcp[:3, 3] - first.command.T_world_tcp[:3, 3])
    turned = np.degrees(np.arccos(np.clip(again.command.direction @ first.command.direction, -1, 1)))
    assert moved >= 0.02 or turned >= 30
    same = choose_push(0, [h], [RECT], cloud([h]), CFG, anywhere)
    assert same is not None and np.allclose(same.command.T_world_tcp, first.command.T_world_tcp)
