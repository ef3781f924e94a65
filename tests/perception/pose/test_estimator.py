"""The estimator's choice of path: a box segment that fails the bounding-box gate (a block standing
on its end) first takes the fast path, kept when it verifies against the depth
(``perception.fast_first``); the general path only when it does not."""

import numpy as np
import pytest
import raycast_scenes as rs

from binpick.config import Config, replace
from binpick.geometry import look_at, make_pose, rotation_from_euler
from binpick.parts import get_part
from binpick.perception.evaluate import pose_error
from binpick.perception.pose import FreeSpace, PoseEstimator
from binpick.perception.segment import segment_frame

CFG = Config()


def _standing(name):
    """A part of ``name`` standing on its end in the bin, seen from straight above (its segment, the
    end face, fails the gate), the segment's points and normals, the frame's depth as a FreeSpace,
    and the true pose."""
    part = get_part(name)
    T = make_pose(rotation_from_euler("yz", [np.pi / 2, 0.4]), np.array([0.02, -0.01, part.extents[0] / 2]))
    eye = T[:3, 3] + np.array([0.0, 0.0, 0.45])
    f = rs.add_noise(rs.render(CFG, part, [T], T_world_cam=look_at(eye, T[:3, 3])), np.random.default_rng(3))
    seg = segment_frame(f, CFG.bin, CFG.perception, part)
    labels = seg.labels[seg.labels >= 0]
    big = np.bincount(labels).argmax()
    sel = seg.labels == big
    view = FreeSpace(f.depth, f.K, f.T_world_cam, seg.floor_offset)
    return part, seg.points[sel], seg.normals[sel], f.T_world_cam[:3, 3], view, T


@pytest.fixture(scope="module")
def standing_block():
    """A rect block standing on its 30 x 20 mm end (see :func:`_standing`)."""
    return _standing("rect")


def _estimate(part, cfg, P, N, cam, view):
    est = PoseEstimator(part, cfg.perception)
    calls = []
    general = est.estimate_general
    est.estimate_general = lambda *a: calls.append(1) or general(*a)  # type: ignore[method-assign]
    assert not est.bbox_matches(P) and est.fits_inside(P)  # the pool sends it to the general path
    return est.estimate(P, N, cam, view, general=True), len(calls)


def test_gate_failing_block_keeps_its_verified_fast_pose(standing_block):
    part, P, N, cam, view, T = standing_block
    r, general_calls = _estimate(part, CFG, P, N, cam, view)
    assert general_calls == 0
    t_err, r_err = pose_error(part, r[0], T)
    assert t_err < 0.003 and r_err < np.radians(3)
    # without the rule the general path is taken
    _r, general_calls = _estimate(part, replace(CFG, **{"perception.fast_first": False}), P, N, cam, view)
    assert general_calls == 1


def test_fast_pose_that_overhangs_the_measured_outline_does_not_verify(standing_block):
    part, _P, _N, _cam, view, T = standing_block
    est = PoseEstimator(part, CFG.perception)
    assert est.fast_verified(T, view)
    lying = make_pose(rotation_from_euler("z", [0.4]), np.array([0.02, -0.01, part.extents[2] / 2]))
    assert not est.fast_verified(lying, view)  # lying where the sensor saw the floor


def test_gate_failing_cylinder_keeps_the_general_path():
    # cylinders take the general path (it snaps a lying one level), fast_first or not
    part, P, N, cam, view, _T = _standing("cyl")
    _r, general_calls = _estimate(part, CFG, P, N, cam, view)
    assert general_calls == 1
