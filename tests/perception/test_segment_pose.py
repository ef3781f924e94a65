import dataclasses

import numpy as np
import pytest
import raycast_scenes as rs

from binpick.config import Config, replace
from binpick.geometry import make_pose, rotation_from_euler
from binpick.parts import get_part
from binpick.perception.evaluate import match_poses, segmentation_errors, truth_labels
from binpick.perception.pipeline import Perceiver
from binpick.perception.segment import segment_frame

CFG = replace(Config(), **{"perception.max_objects": 9})


def _scene(part, seed, layout="flat", count=9, noise=True):
    rng = np.random.default_rng(seed)
    poses = rs.make_layout(part, rng, count=count, layout=layout)
    f = rs.render(CFG, part, poses)
    return poses, (rs.add_noise(f, rng) if noise else f)


@pytest.mark.parametrize("name", ["rect", "cyl"])
def test_single_part_pose_within_tolerance(name):
    part = get_part(name)
    T = make_pose(rotation_from_euler("z", [0.4]), np.array([0.02, -0.01, rs.rest_height(part)]))
    f = rs.add_noise(rs.render(CFG, part, [T]), np.random.default_rng(1))
    with Perceiver(CFG, part) as per:
        res = per.observe(f)
    assert len(res.hypotheses) == 1
    h = res.hypotheses[0]
    m = match_poses(part, res.hypotheses, [T])[0]
    assert m.t_err < 0.0015 and np.degrees(m.r_err) < 2.0
    assert h.fitness > 0.9 and h.rmse < 0.002 and not h.reused


def test_empty_bin_gives_nothing():
    part = get_part("rect")
    f = rs.add_noise(rs.render(CFG, part, []), np.random.default_rng(0))
    assert segment_frame(f, CFG.bin, CFG.perception, part).n_segments == 0


@pytest.mark.parametrize("name", ["rect", "cyl"])
def test_nine_touching_parts_segmented_and_found(name):
    part = get_part(name)
    poses, f = _scene(part, 3)
    seg = segment_frame(f, CFG.bin, CFG.perception, part)
    err = segmentation_errors(seg.labels, truth_labels(part, seg.points, poses))
    assert seg.n_segments == 9 and err["undersegmented"] == 0
    with Perceiver(CFG, part) as per:
        res = per.observe(f)
    m = match_poses(part, res.hypotheses, poses)
    assert sum(x.t_err < 0.003 and np.degrees(x.r_err) < 4 for x in m) == 9


def test_flush_cylinders_come_apart():
    part = get_part("cyl")
    r = part.dims[0]
    poses = [make_pose(t=np.array([0.0, y, r])) for y in (-r, r)]  # touching side by side
    f = rs.add_noise(rs.render(CFG, part, poses), np.random.default_rng(2))
    seg = segment_frame(f, CFG.bin, CFG.perception, part)
    assert seg.n_segments == 2


def test_flush_box_tops_split_by_area():
    part = get_part("rect")
    poses = [make_pose(t=np.array([x, 0.0, 0.01])) for x in (-0.03, 0.03)]  # end to end, no gap
    f = rs.render(CFG, part, poses)
    seg = segment_frame(f, CFG.bin, CFG.perception, part)
    assert seg.n_segments == 2
    err = segmentation_errors(seg.labels, truth_labels(part, seg.points, poses))
    assert err["undersegmented"] == 0
    no_split = segment_frame(f, CFG.bin, CFG.perception, None)
    assert no_split.n_segments == 1


def test_flush_boxes_standing_on_a_side_split_by_that_face():
    """Two blocks on their 60 x 20 mm sides, flush: their tops make one 60 x 40 mm segment that is
    no larger than the block's largest face; high enough for standing blocks, it is split in two
    (the last two parts of a deep bin were left so, "no part seen")."""
    part = get_part("rect")
    R = rotation_from_euler("x", [np.pi / 2])  # the 30 mm extent vertical
    h = part.dims[1] / 2
    poses = [make_pose(R, np.array([0.02, y, h])) for y in (-0.01, 0.01)]
    f = rs.add_noise(rs.render(CFG, part, poses), np.random.default_rng(3))
    seg = segment_frame(f, CFG.bin, CFG.perception, part)
    assert seg.n_segments == 2
    assert segmentation_errors(seg.labels, truth_labels(part, seg.points, poses))["undersegmented"] == 0
    assert segment_frame(f, CFG.bin, CFG.perception, None).n_segments == 1
    with Perceiver(CFG, part) as per:
        m = match_poses(part, per.observe(f).hypotheses, poses)
    assert sum(x.t_err < 0.003 and np.degrees(x.r_err) < 4 for x in m) == 2
    # one block lying flat, its 60 x 30 top at 20 mm: not split
    lying = make_pose(t=np.array([0.0, 0.0, 0.01]))
    flat = rs.add_noise(rs.render(CFG, part, [lying]), np.random.default_rng(4))
    assert segment_frame(flat, CFG.bin, CFG.perception, part).n_segments == 1


def test_floor_confirmed_by_plane_fit():
    part = get_part("rect")
    poses = rs.make_layout(part, np.random.default_rng(4), count=3)
    T = rs.default_frame_pose(CFG)
    T_true = T.copy()
    T_true[2, 3] += 0.006  # the camera is 6 mm higher than it believes: the floor appears at -6 mm
    f = dataclasses.replace(rs.render(CFG, part, poses, T_world_cam=T_true), T_world_cam=T)
    seg = segment_frame(f, CFG.bin, CFG.perception, part)
    assert seg.floor_offset == pytest.approx(-0.006, abs=0.001)
    assert seg.n_segments == 3


def test_reuse_when_nothing_moved_and_not_for_a_moved_part():
    part = get_part("rect")
    poses, f1 = _scene(part, 5)
    rng = np.random.default_rng(99)
    with Perceiver(CFG, part) as per:
        r1 = per.observe(f1)
        assert len(r1.hypotheses) == 9 and not any(h.reused for h in r1.hypotheses)
        f2 = rs.add_noise(rs.render(CFG, part, poses), rng)  # same scene, new noise
        r2 = per.observe(f2)
        assert all(h.reused for h in r2.hypotheses) and len(r2.hypotheses) == 9
        moved = [p.copy() for p in poses]
        moved[4][:3, 3] = [0.0, 0.085, moved[4][2, 3]]  # pushed into the free space of the bin
        f3 = rs.add_noise(rs.render(CFG, part, moved), rng)
        r3 = per.observe(f3)
    m = match_poses(part, r3.hypotheses, moved)
    assert m[4].hypothesis >= 0 and not r3.hypotheses[m[4].hypothesis].reused
    assert m[4].t_err < 0.002 and np.degrees(m[4].r_err) < 2
    others = [r3.hypotheses[x.hypothesis].reused for i, x in enumerate(m) if i != 4 and x.hypothesis >= 0]
    assert len(others) == 8 and sum(others) >= 7


def test_picked_part_dropped_by_algorithm_1():
    part = get_part("rect")
    poses, f1 = _scene(part, 6)
    with Perceiver(CFG, part) as per:
        per.observe(f1)
        rest = poses[:4] + poses[5:]
        r2 = per.observe(rs.add_noise(rs.render(CFG, part, rest), np.random.default_rng(7)))
    assert r2.merge is not None and len(r2.merge.dropped) >= 1
    assert len(r2.hypotheses) == 8
    m = match_poses(part, r2.hypotheses, [poses[4]])
    assert m[0].hypothesis < 0  # nothing is left where the picked part lay


def test_deterministic():
    part = get_part("cyl")
    _, f = _scene(part, 8)
    outs = []
    for _ in range(2):
        with Perceiver(CFG, part) as per:
            outs.append(per.observe(f))
    a, b = outs
    np.testing.assert_array_equal(a.labels, b.labels)
    assert len(a.hypotheses) == len(b.hypotheses)
    for x, y in zip(a.hypotheses, b.hypotheses, strict=True):
        # Open3D's multi-threaded reductions may differ in the last bits.
        np.testing.assert_allclose(x.T_world_obj, y.T_world_obj, atol=1e-9)


@pytest.mark.parametrize("name", ["rect", "cyl"])
def test_no_reuse_for_a_part_turned_or_shifted_in_place(name):
    part = get_part(name)
    T = make_pose(rotation_from_euler("z", [0.3]), np.array([0.0, 0.0, rs.rest_height(part)]))
    rng = np.random.default_rng(3)
    turned = T.copy()
    turned[:3, :3] = rotation_from_euler("z", [0.1]) @ T[:3, :3]
    shifted = T.copy()
    shifted[:3, 3] += [0.003, 0.0, 0.0]
    with Perceiver(CFG, part) as per:
        per.observe(rs.add_noise(rs.render(CFG, part, [T]), rng))
        same = per.observe(rs.add_noise(rs.render(CFG, part, [T]), rng))
        assert [h.reused for h in same.hypotheses] == [True]
        for T2 in (turned, shifted):
            per.observe(rs.add_noise(rs.render(CFG, part, [T]), rng))
            r = per.observe(rs.add_noise(rs.render(CFG, part, [T2]), rng))
            assert [h.reused for h in r.hypotheses] == [False]
            m = match_poses(part, r.hypotheses, [T2])[0]
            assert m.t_err < 0.0015 and np.degrees(m.r_err) < 2


def test_process_pool_gives_the_serial_result():
    from binpick.perception.pose import PosePool

    part = get_part("cyl")
    _, f = _scene(part, 9)
    with Perceiver(CFG, part) as serial:
        a = serial.observe(f)
    with PosePool(part, CFG.perception, workers=2, backend="process") as pool, \
            Perceiver(CFG, part, pool=pool) as par:
        b = par.observe(f)
    assert len(a.hypotheses) == len(b.hypotheses) == 9
    for x, y in zip(a.hypotheses, b.hypotheses, strict=True):
        np.testing.assert_allclose(x.T_world_obj, y.T_world_obj, atol=1e-9)


def test_user_mesh_part_by_pca_guesses_and_icp():
    import trimesh

    from binpick.parts import Part

    rect = get_part("rect")
    mesh = trimesh.creation.box(extents=(0.06, 0.04, 0.02))
    part = Part("meshbox", mesh, rect.symmetry, "mesh", (0.06, 0.04, 0.02))  # no box shortcut
    T = make_pose(rotation_from_euler("z", [1.2]), np.array([0.02, -0.01, 0.01]))
    f = rs.add_noise(rs.render(CFG, part, [T]), np.random.default_rng(1))
    with Perceiver(CFG, part) as per:
        res = per.observe(f)
    m = match_poses(part, res.hypotheses, [T])[0]
    assert m.t_err < 0.0015 and np.degrees(m.r_err) < 2.0


def test_stale_carried_points_do_not_hide_a_part():
    """A segment whose carried-over points still show where the part lay before a neighbour's pick
    pushed it is too big for the part; its current view is not, and it still gets its pose."""
    from binpick.perception.pose import PosePool, SegmentInput

    part = get_part("rect")
    z = rs.rest_height(part)
    T_now = make_pose(rotation_from_euler("z", [0.2]), np.array([0.0, 0.0, z]))
    T_before = T_now.copy()
    T_before[:3, 3] += T_now[:3, 0] * 0.03  # 30 mm along its long axis
    views = []
    for T in (T_now, T_before):
        f = rs.add_noise(rs.render(CFG, part, [T]), np.random.default_rng(3))
        with Perceiver(CFG, part) as per:
            r = per.observe(f)
        views.append((r.points, r.normals, f.T_world_cam[:3, 3]))
    (p_now, n_now, cam), (p_old, n_old, _) = views
    far_old = np.linalg.norm(p_old[:, None, :2] - p_now[None, ::25, :2], axis=2).min(axis=1) > 0.004
    seg = SegmentInput(0, np.vstack([p_now, p_old[far_old]]), np.vstack([n_now, n_old[far_old]]),
                       np.r_[np.ones(len(p_now), bool), np.zeros(int(far_old.sum()), bool)])
    pool = PosePool(part, CFG.perception)
    try:
        assert not pool.estimator.bbox_matches(seg.points)  # the merged segment is oversized
        hyps = pool.estimate([seg], cam)
    finally:
        pool.close()
    assert len(hyps) == 1
    m = match_poses(part, hyps, [T_now])[0]
    assert m.t_err < 0.002 and np.degrees(m.r_err) < 2.0


def test_boxes_seen_obliquely_are_held_by_their_side_faces():
    """From 42 deg the top face loses its far edge at the depth jump; the side faces in view hold
    the position (perception.box_side_faces), which the top face's extent alone does not."""
    from binpick.config import replace
    from binpick.geometry import look_at

    part = get_part("rect")
    med = {}
    for flag in (True, False):
        cfg = replace(CFG, **{"perception.box_side_faces": flag})
        errs = []
        for s in range(3):
            rng = np.random.default_rng(s)
            poses = rs.make_layout(part, rng, count=4)
            T_cam = look_at(np.array([0.20, -0.30, 0.42]), np.zeros(3))  # 42 deg from straight down
            f = rs.add_noise(rs.render(cfg, part, poses, T_cam), rng)
            with Perceiver(cfg, part) as per:
                res = per.observe(f)
            errs += [m.t_err for m in match_poses(part, res.hypotheses, poses) if m.hypothesis >= 0]
        med[flag] = float(np.median(errs))
    assert med[True] < 0.0006 < 0.0009 < med[False]


def test_free_space_test_ignores_points_behind_the_camera_or_off_any_image():
    import warnings

    from binpick.perception.pose import FreeSpace

    K = np.array([[570.0, 0, 320], [0, 570.0, 240], [0, 0, 1]])
    fs = FreeSpace(np.full((480, 640), 0.5, np.float32), K, np.eye(4))
    pts = np.array([[[0.0, 0.0, 0.3], [0.1, 0.0, 0.0], [0.0, 0.0, -0.2], [np.nan, 0.0, 0.3]]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # no cast of inf / nan to pixel indices
        v = fs.violations(pts, np.ones((1, 4), bool), 0.005)
    assert v[0] == 1.0  # only the point in front, seen through (0.3 m < 0.5 m), has a measurement


@pytest.mark.parametrize(("xy", "eye"), [((0.0, 0.0), (-0.10, 0.0, 0.60)), ((0.05, 0.03), (0.0, 0.0, 0.45))])
def test_a_standing_cylinder_is_not_laid_down(xy, eye):
    """A cylinder on its end between two lying ones: seen end-on, its top face's widest direction
    was taken for the axis and it was laid down, 22 mm and 88 deg off (both cases here, before the
    end-face guess and the visible-surface judgement between the guesses)."""
    from binpick.geometry import look_at

    part = get_part("cyl")
    cfg = replace(Config(), **{"scene.count": 3})
    up = make_pose(rotation_from_euler("y", [np.pi / 2]), [xy[0], xy[1], 0.03])
    poses = [up, make_pose(np.eye(3), [0.0, 0.08, 0.015]), make_pose(np.eye(3), [0.0, -0.08, 0.015])]
    frame = rs.add_noise(rs.render(cfg, part, poses, look_at(np.array(eye), np.zeros(3))),
                         np.random.default_rng(0))
    with Perceiver(cfg, part) as per:
        m = match_poses(part, list(per.observe(frame).hypotheses), poses)
    assert m[0].hypothesis >= 0 and m[0].t_err < 0.003 and np.degrees(m[0].r_err) < 4.0
