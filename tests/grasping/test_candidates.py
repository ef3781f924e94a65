from __future__ import annotations

import itertools

import numpy as np
import pytest

from binpick.config import BinConfig
from binpick.geometry import make_pose, random_rotation
from binpick.grasping.candidates import (
    SubsetScores,
    bin_prune_mask,
    make_candidates,
    split_subsets,
    walk_subsets,
)
from binpick.types import ObjectHypothesis

DOWN = np.column_stack([[-1, 0, 0], [0, 1, 0], [0, 0, -1]]).astype(float)  # approach straight down


def _hyps(rng, n):
    return [
        ObjectHypothesis("rect", make_pose(random_rotation(rng), rng.uniform(-0.1, 0.1, 3)), 1.0, 0.0)
        for _ in range(n)
    ]


def test_candidate_transform_composition(rect_db):
    rng = np.random.default_rng(0)
    hyps = _hyps(rng, 3)
    c = make_candidates(rect_db, hyps)
    d = len(rect_db)
    assert len(c) == 3 * d
    for j, h in enumerate(hyps):
        R_o, r_o = h.T_world_obj[:3, :3], h.T_world_obj[:3, 3]
        for i in (0, 7, d - 1):
            k = j * d + i
            assert c.grasp[k] == i and c.hypothesis[k] == j
            assert np.allclose(c.T_world_tcp[k, :3, 3], r_o + R_o @ rect_db.T_obj_tcp[i, :3, 3])
            assert np.allclose(c.T_world_tcp[k, :3, :3], R_o @ rect_db.T_obj_tcp[i, :3, :3])
            assert np.allclose(c.T_world_tcp[k], h.T_world_obj @ rect_db.T_obj_tcp[i])
            assert c.opening[k] == rect_db.opening[i] and c.stability[k] == rect_db.stability[i]
    assert len(make_candidates(rect_db, [])) == 0


@pytest.mark.parametrize("n", [9, 10, 11, 12, 517])
@pytest.mark.parametrize("f", [1, 3, 4])
def test_subsets_equal_within_one_and_ordered(n, f):
    I = np.round(np.random.default_rng(n).random(n), 2)  # rounded: ties
    subsets, thr = split_subsets(I, f)
    sizes = [len(s) for s in subsets]
    assert len(subsets) == f and sum(sizes) == n and max(sizes) - min(sizes) <= 1
    assert np.array_equal(np.sort(np.concatenate(subsets)), np.arange(n))
    for a, b in itertools.pairwise(subsets):
        assert I[a].min() >= I[b].max()
    assert len(thr) == f - 1 and np.all(np.diff(thr) <= 0)


@pytest.mark.parametrize("depth", [0.10, 0.06])
def test_bin_pruning(small_cfg, depth):
    hand = small_cfg.hand
    b = BinConfig(inner_size=(0.30, 0.24, depth), wall_thickness=0.01)  # inner half sizes 0.15, 0.12
    up = DOWN @ np.diag([1.0, -1.0, -1.0])  # approach from below (z up)
    poses = np.stack(
        [
            make_pose(DOWN, [0.0, 0.0, 0.005]),  # top-down in the middle: kept
            make_pose(DOWN, [0.0, 0.0, 0.0005]),  # fingertips below the floor clearance
            make_pose(up, [0.0, 0.0, 0.03]),  # from below the floor
            make_pose(DOWN, [0.145, 0.0, 0.005]),  # fingers/palm overlap the +x wall (inner half 0.15)
            make_pose(DOWN, [0.0, 0.10, 0.005]),  # closing along y: the +y finger (to 0.128) in the wall
            make_pose(DOWN, [0.0, 0.06, 0.005]),  # near that wall but clear of it
            make_pose(DOWN, [0.0, 0.09, 0.005]),  # fingers clear (to 0.118), palm (to 0.145) at z 0.065+
        ]
    )
    keep = bin_prune_mask(poses, np.full(len(poses), 0.04), hand, b, small_cfg.grasping.floor_clearance)
    # the palm runs through the wall only when the rim is above it (0.10 deep bin, not 0.06)
    assert keep.tolist() == [True, False, False, False, False, True, depth < 0.065]
    # a 50 deg tilted approach from -x: its hand clears the rim from the middle, not from near the -x wall
    tilt = np.radians(50)
    z = np.array([np.sin(tilt), 0.0, -np.cos(tilt)])
    y = np.array([0.0, 1.0, 0.0])
    R = np.column_stack([np.cross(y, z), y, z])
    ok = bin_prune_mask(
        np.stack([make_pose(R, [0.0, 0.0, 0.02]), make_pose(R, [-0.10, 0.0, 0.02])]),
        np.full(2, 0.04),
        hand,
        b,
        small_cfg.grasping.floor_clearance,
    )
    assert ok.tolist() == [True, False]


def test_walk_stops_at_first_subset_with_a_success(rect_db, small_cfg):
    hyps = [ObjectHypothesis("rect", make_pose(t=[x, 0.0, 0.01]), 1.0, 0.0) for x in (-0.07, 0.0, 0.07)]
    c = make_candidates(rect_db, hyps)
    subsets, _ = split_subsets(c.stability, 3)
    calls: list[np.ndarray] = []

    def feasible(T, opening):
        keep = bin_prune_mask(T, np.full(len(T), 0.0), small_cfg.hand, small_cfg.bin, 0.0)
        assert keep.all(), "pruned candidates must never reach IK"
        # each candidate is checked at its own preshape opening
        rows = [int(np.flatnonzero(np.all(np.isclose(c.T_world_tcp, t), axis=(1, 2)))[0]) for t in T]
        np.testing.assert_array_equal(opening, c.opening[rows])
        calls.append(T)
        return np.ones(len(T), dtype=bool)

    second = set(subsets[1].tolist())

    def scorer(sub):
        # success only for the candidates of the second subset
        ids = [
            int(np.flatnonzero(np.all(np.isclose(c.T_world_tcp, T), axis=(1, 2)))[0]) for T in sub.T_world_tcp
        ]
        succ = np.array([i in second for i in ids])
        return SubsetScores(sub.stability.copy(), succ)

    res = walk_subsets(c, 3, small_cfg.hand, small_cfg.bin, small_cfg.grasping, feasible, scorer)
    assert res.success and res.subset == 1 and int(res.best) in second
    assert len(calls) == 2, "the third subset is never checked"
    assert res.counts["pruned"] > 0 and res.counts["feasible"] == res.counts["checked"]
    # nothing feasible: no grasp
    none = walk_subsets(
        c, 3, small_cfg.hand, small_cfg.bin, small_cfg.grasping, lambda T, o: np.zeros(len(T), bool), scorer
    )
    assert none.best is None and not none.success
    # no predicted success anywhere: the best-scored feasible candidate, flagged as not a success
    fail = walk_subsets(
        c,
        3,
        small_cfg.hand,
        small_cfg.bin,
        small_cfg.grasping,
        lambda T, opening: np.ones(len(T), bool),
        lambda s: SubsetScores(s.stability.copy(), np.zeros(len(s), bool)),
    )
    assert fail.best is not None and not fail.success and fail.counts["subsets"] == 3


def test_robot_feasibility_adapter():
    from binpick.grasping.candidates import robot_feasibility

    class FakeRobot:
        def __init__(self):
            self.calls = []

        def grasp_feasible(self, T, approach_distance=None, opening=None):
            self.calls.append((len(T), approach_distance, tuple(opening)))
            return T[:, 2, 2] < 0

    r = FakeRobot()
    f = robot_feasibility(r, 0.1)
    T = np.stack([make_pose(DOWN), make_pose(np.eye(3))])
    assert f(T, np.array([0.03, 0.05])).tolist() == [True, False] and r.calls == [(2, 0.1, (0.03, 0.05))]


def test_turns_about_the_closing_axis_keep_the_contacts_and_lean_the_approach(rect_db):
    from binpick.grasping.candidates import tilted_about_closing_axis

    rng = np.random.default_rng(3)
    c = make_candidates(rect_db, _hyps(rng, 2))
    t = tilted_about_closing_axis(c, 30.0, 10.0)
    assert len(t) == 6 * len(c)  # +-10, +-20, +-30 deg
    T0 = np.tile(c.T_world_tcp, (6, 1, 1))
    assert np.allclose(t.T_world_tcp[:, :3, 3], T0[:, :3, 3])  # the TCP stays where it was
    assert np.allclose(t.T_world_tcp[:, :3, 1], T0[:, :3, 1])  # the fingers close along the same axis
    lean = np.degrees(np.arccos(np.clip(np.einsum("na,na->n", t.T_world_tcp[:, :3, 2], T0[:, :3, 2]), -1, 1)))
    assert sorted(set(np.round(lean, 6))) == [10.0, 20.0, 30.0]
    assert np.array_equal(t.grasp, np.tile(c.grasp, 6))
    assert np.array_equal(t.hypothesis, np.tile(c.hypothesis, 6))
    assert len(tilted_about_closing_axis(c, 0.0, 10.0)) == 0


def test_rolls_about_the_finger_axis_lean_the_closing_axis_and_keep_the_tcp(rect_db):
    from binpick.grasping.candidates import rolled_about_finger_axis

    rng = np.random.default_rng(4)
    c = make_candidates(rect_db, _hyps(rng, 2))
    r = rolled_about_finger_axis(c, 10.0, 5.0)
    assert len(r) == 4 * len(c)  # +-5, +-10 deg
    T0 = np.tile(c.T_world_tcp, (4, 1, 1))
    assert np.allclose(r.T_world_tcp[:, :3, 3], T0[:, :3, 3])  # the TCP stays where it was
    assert np.allclose(r.T_world_tcp[:, :3, 0], T0[:, :3, 0])  # about the fingers' width axis
    lean = np.degrees(np.arccos(np.clip(np.einsum("na,na->n", r.T_world_tcp[:, :3, 1], T0[:, :3, 1]), -1, 1)))
    assert sorted(set(np.round(lean, 6))) == [5.0, 10.0]
    assert np.array_equal(r.grasp, np.tile(c.grasp, 4))
    assert len(rolled_about_finger_axis(c, 0.0, 5.0)) == 0


def test_symmetric_copies_turn_a_rolled_cylinders_grasps_back_down():
    """A cylinder estimated rolled over its axis (its pose is ambiguous about it) has the database's
    top-down grasps pointing up; the copies by its revolution hold them pointing down again."""
    from binpick.config import Config
    from binpick.geometry import rotation_from_euler
    from binpick.grasping.candidates import symmetric_copies
    from binpick.grasping.database import load_or_build
    from binpick.parts import get_part

    cfg, cyl = Config(), get_part("cyl")
    db = load_or_build(cyl, cfg.hand, cfg.grasping)
    down = lambda c: int(np.sum(c.T_world_tcp[:, 2, 2] < -np.cos(np.radians(20))))  # noqa: E731
    upright = make_candidates(db, [ObjectHypothesis("cyl", make_pose(None, [0, 0, 0.015]), 1.0, 0.0)])
    rolled = [ObjectHypothesis("cyl", make_pose(rotation_from_euler("x", [np.radians(180)]), [0, 0, 0.015]),
                               1.0, 0.0)]
    c = make_candidates(db, rolled)
    assert down(c) < down(upright) // 4
    s = cyl.symmetry
    copies = symmetric_copies(c, rolled, s.discrete, s.axis)
    assert len(copies) == (12 * s.order - 1) * len(c)  # every 30 deg about the axis, with the flips
    assert down(copies) >= down(upright)
    # each copy is the same grasp of the same part: in the part's frame, a symmetry of the original
    T_o = np.linalg.inv(rolled[0].T_world_obj) @ copies.T_world_tcp
    V = cyl.mesh.vertices
    for k in (0, len(copies) // 2):
        g = T_o[k, :3, :3] @ np.linalg.inv((np.linalg.inv(rolled[0].T_world_obj) @ c.T_world_tcp[
            k % len(c)])[:3, :3])
        moved = V @ g.T
        radius = np.linalg.norm(V[:, 1:], axis=1).max()
        assert abs(np.linalg.norm(moved[:, 1:], axis=1).max() - radius) < 1e-6


def test_nearest_wall():
    from binpick.grasping.candidates import nearest_wall

    b = BinConfig()
    hx = b.inner_size[0] / 2
    assert nearest_wall(np.array([[hx - 0.003, 0.0, 0.01], [hx - 0.03, 0.0, 0.01]]), b) == \
        pytest.approx(("+x", 0.003))
    wall, gap = nearest_wall(np.array([[0.0, -b.inner_size[1] / 2 - 0.001, 0.0]]), b)
    assert wall == "-y" and gap == pytest.approx(-0.001)


def test_a_part_estimated_inside_a_wall_has_its_grasps_moved_out_with_it(rect_db):
    from binpick.grasping.candidates import out_of_walls
    from binpick.parts import get_part

    b, rect = BinConfig(), get_part("rect")
    hx = b.inner_size[0] / 2
    T_in = make_pose(None, [hx - 0.03 + 0.004, 0.0, 0.01])  # 4 mm into the +x wall
    T_ok = make_pose(None, [0.0, 0.0, 0.01])
    hyps = [ObjectHypothesis("rect", T_in, 1.0, 0.0), ObjectHypothesis("rect", T_ok, 1.0, 0.0)]
    c = make_candidates(rect_db, hyps)
    moved, shift = out_of_walls(c, hyps, rect.mesh.vertices, b)
    assert shift == pytest.approx(np.array([[-0.004, 0.0, 0.0], [0.0, 0.0, 0.0]]))
    d = moved.T_world_tcp[:, :3, 3] - c.T_world_tcp[:, :3, 3]
    assert np.allclose(d[c.hypothesis == 0], [-0.004, 0, 0]) and np.allclose(d[c.hypothesis == 1], 0)
    assert np.allclose(moved.T_world_tcp[:, :3, :3], c.T_world_tcp[:, :3, :3])


def test_walk_until_walks_past_a_narrow_success(small_cfg, rect_db):
    """``until``: a subset whose best success scores below it does not end the walk; a later
    subset's higher-scored success is taken, and with none reaching it the best success walked."""
    hyps = [ObjectHypothesis("rect", make_pose(t=[x, 0.0, 0.01]), 1.0, 0.0) for x in (-0.07, 0.0, 0.07)]
    c = make_candidates(rect_db, hyps)
    subsets, _ = split_subsets(c.stability, 3)
    row = {tuple(np.round(c.T_world_tcp[i], 9).ravel()): int(i) for i in range(len(c))}
    which = {int(i): k for k, idx in enumerate(subsets) for i in idx}

    def scorer_with(scores):
        def scorer(sub):
            ks = [which[row[tuple(np.round(T, 9).ravel())]] for T in sub.T_world_tcp]
            sc = np.array([scores[k] for k in ks])
            return SubsetScores(sc, sc >= 0.5)
        return scorer

    def walk(scores, until):
        return walk_subsets(c, 3, small_cfg.hand, small_cfg.bin, small_cfg.grasping,
                            lambda T, o: np.ones(len(T), bool), scorer_with(scores), until=until)

    paper = walk((0.55, 0.9, 0.7), None)
    assert paper.success and paper.subset == 0  # Algorithm 1: the first success, however narrow
    walked = walk((0.55, 0.9, 0.7), 0.8)
    assert walked.success and walked.subset == 1 and walked.counts["subsets"] == 2
    assert walked.scores is not None and walked.scores.score.max() == 0.9
    # no subset reaches 0.95: the best success of all three
    best = walk((0.55, 0.9, 0.7), 0.95)
    assert best.success and best.subset == 1 and best.counts["subsets"] == 3
    # a failure-only later subset does not displace an earlier narrow success
    narrow = walk((0.55, 0.3, 0.2), 0.8)
    assert narrow.success and narrow.subset == 0
