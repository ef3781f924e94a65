"""The general path in piles (issue 9): seeded simulated pile scenes of the example shapes, the
same scenes as ``benchmarks/pose_timing.py`` (seed 3000 + s), each a case that one fix resolves.

Measured before each fix (the part that was missed, by pose error):

* verification against the measured depth (``visible_surface_violation``): tall piles 3007 and
  3008, one part turned by 105 deg onto its neighbouring face (it fitted the segment as well as the
  truth); the flip returns with ``verify_finalists = 1`` (3007) or ``verify_slack_px = 0`` (3008;
  since the wider search of ``SHIFT_LEVELS``, 3007 no longer needs the slack);
* ICP onto the camera-facing model points only: ring pile 3004, two rings standing on their rims
  registered onto their inner mantle (10 mm off) and dropped, 7 of 9 found;
* principal-axis hypotheses in every assignment: tall pile 3004, 7 of 9 found;
* their placement by what the camera sees of the model (its own occlusion included): tall pile
  3003, 7 of 9 found;
* every yaw for a resting pose when the segment is well short of it (``PARTIAL_EXTENT``): bracket
  pile 3009, part 0 (40 % hidden) 11 mm and 180 deg off;
* shifts of up to 16 mm, and along the view (``SHIFT_LEVELS``): bracket pile 3007, part 3, whose
  upright leg the segmentation cut off, 19 mm and 118 deg off; bracket pile 3001, part 5, lying on
  its back with its leg hidden below, 15 mm and 180 deg off;
* resting poses modulo symmetry (``Part.resting_poses``: a ring's mantle is one resting pose, not 64
  facets of 0.4 % each, dropped) and the tilt onto them modulo symmetry (``_rest_snap``): ring pile
  3002, part 7, lying on its mantle on the floor, its axis 11 deg off.
"""

from __future__ import annotations

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.parts import get_part
from binpick.perception.evaluate import detection_counts, match_poses
from binpick.perception.pipeline import Perceiver
from binpick.shapes import write_example

CFG = replace(Config(), **{"perception.max_objects": 9})


@pytest.fixture(scope="module")
def shapes(tmp_path_factory):
    d = tmp_path_factory.mktemp("shapes")
    return {name: get_part(write_example(name, d)) for name in ("tall", "ring", "bracket")}


def test_visible_surface_violation_on_a_ray_cast_frame(shapes):
    import raycast_scenes as rs

    from binpick.geometry import make_pose
    from binpick.perception.pose import FreeSpace, PoseEstimator

    part = shapes["tall"]
    Ts, _probs = part.stable_poses
    T = Ts[0].copy()
    T[:2, 3] = [0.01, -0.02]
    frame = rs.add_noise(rs.render(CFG, part, [T]), np.random.default_rng(0))
    view = FreeSpace(frame.depth, frame.K, frame.T_world_cam, 0.0)
    est = PoseEstimator(part, CFG.perception)

    def moved(d):
        out = T.copy()
        out[:3, 3] += d
        return out

    assert est.visible_surface_violation(T, view) == 0.0
    # 2 mm off: the model overhangs the measured outline by a band that 3 px of slack forgive
    for d in ([0.002, 0, 0], [0, 0.002, 0]):
        assert est.visible_surface_violation(moved(d), view) > 0.02
        assert est.visible_surface_violation(moved(d), view, 3) == 0.0
    assert est.visible_surface_violation(moved([0, 0.006, 0]), view, 3) > 0.2
    # lying on its neighbouring face in the same place: the sensor saw the floor where it would be
    other = make_pose(Ts[1][:3, :3], np.r_[T[:2, 3], Ts[1][2, 3]])
    assert est.visible_surface_violation(other, view, 3) > 0.15


def _pile(part, seed: int):
    from binpick.experiments.pose_timing import default_view_capture
    from binpick.sim.world import SimWorld

    with SimWorld.build(CFG, part, seed, layout="pile") as world:
        return default_view_capture(world), list(world.truth.poses())


def _found(part, frame, truth, cfg=CFG):
    with Perceiver(cfg, part) as per:
        m = match_poses(part, per.observe(frame).hypotheses, truth)
    r = [float(np.degrees(x.r_err)) for x in m if x.hypothesis >= 0]
    return detection_counts(m, len(m))["detected"], r


@pytest.mark.parametrize("seed, off", [
    (3007, {"perception.verify_finalists": 1}),
    (3008, {"perception.verify_slack_px": 0})])
def test_a_part_turned_onto_its_neighbouring_face_is_rejected(shapes, seed, off):
    part = shapes["tall"]
    frame, truth = _pile(part, seed)
    found, r = _found(part, frame, truth)
    assert found == len(truth) == 9, (found, r)
    found_off, r_off = _found(part, frame, truth, replace(CFG, **off))
    assert found_off < found and max(r_off) > 90, (off, found_off, r_off)


def test_rings_on_their_rim_are_registered_onto_the_facing_mantle(shapes):
    part = shapes["ring"]
    frame, truth = _pile(part, 3004)
    found, r = _found(part, frame, truth)
    assert found == len(truth) == 9, (found, r)


@pytest.mark.parametrize("seed", [3003, 3004])
def test_tall_parts_off_their_resting_poses(shapes, seed):
    part = shapes["tall"]
    frame, truth = _pile(part, seed)
    found, r = _found(part, frame, truth)
    assert found >= 8, (found, r)


@pytest.mark.parametrize("seed, k", [(3009, 0), (3007, 3), (3001, 5)])
def test_a_partly_seen_bracket_is_found_by_the_wider_search(shapes, seed, k):
    part = shapes["bracket"]
    frame, truth = _pile(part, seed)
    with Perceiver(CFG, part) as per:
        m = match_poses(part, per.observe(frame).hypotheses, truth)[k]
    assert m.t_err < 0.003 and m.r_err < np.radians(4), (m.t_err, np.degrees(m.r_err))


def test_a_ring_lying_on_its_mantle_is_tilted_onto_it(shapes):
    part = shapes["ring"]
    frame, truth = _pile(part, 3002)
    with Perceiver(CFG, part) as per:
        m = match_poses(part, per.observe(frame).hypotheses, truth)[7]
    assert abs(truth[7][:3, :3] @ part.symmetry.axis)[2] < 0.01  # the truth: axis level
    assert m.t_err < 0.002 and m.r_err < np.radians(4), (m.t_err, np.degrees(m.r_err))
