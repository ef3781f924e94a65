"""The general path on parts that show little: stepped pins standing on their collars, on the
simulated sensor (issue 20: 0 of 9 found before), and prisms standing on an end face, whose top
face leaves their turn to its outline (issue 20: 3.2-5.4 deg of pure yaw before)."""

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.geometry import make_pose, rotation_from_euler
from binpick.parts import get_part
from binpick.perception.evaluate import detection_counts, match_poses
from binpick.perception.pipeline import Perceiver
from binpick.shapes import write_example

CFG = replace(Config(), **{"perception.max_objects": 9})


def _grid_capture(part, T0, pitch, seed):
    """Nine copies of ``part`` in resting pose ``T0``, a 3 x 3 grid ``pitch`` m apart at seeded
    random yaws, and a simulated capture of them from the default view: (part, frame, poses)."""
    from binpick.sim.cell import build_cell
    from binpick.sim.sensor import SimDepthSensor, default_sensor_pose

    rng = np.random.default_rng(seed)
    poses = []
    for k in range(9):
        r, c = divmod(k, 3)
        T = make_pose(rotation_from_euler("z", [rng.uniform(0, 2 * np.pi)])) @ T0
        T[:2, 3] += [(c - 1) * pitch, (r - 1) * pitch]
        poses.append(T)
    cell = build_cell(CFG, part, np.asarray(poses))
    sensor = SimDepthSensor(cell.model, cell.data, CFG, np.random.default_rng(seed))
    frame = sensor.capture(cell.move_sensor(default_sensor_pose(CFG)))
    return part, frame, poses


@pytest.fixture(scope="module")
def standing_pins(tmp_path_factory):
    """A pin part and a simulated capture (default view) of nine pins standing on their collars."""
    part = get_part(write_example("pin", tmp_path_factory.mktemp("pin")))
    return _grid_capture(part, part.stable_poses[0][0], 0.048, 0)


def _found(part, frame, truth, cfg):
    with Perceiver(cfg, part) as per:
        m = match_poses(part, per.observe(frame).hypotheses, truth)
    return detection_counts(m, len(m))["detected"], [x for x in m if x.hypothesis >= 0]


def test_pins_standing_on_their_collars_are_found(standing_pins):
    part, frame, truth = standing_pins
    found, m = _found(part, frame, truth, CFG)
    assert found >= 8
    assert np.median([x.t_err for x in m]) < 0.0015 and np.median([x.r_err for x in m]) < np.radians(2)
    # without verifying each resting pose's best hypothesis before ICP, ICP lays them down
    found_off, _ = _found(part, frame, truth, replace(CFG, **{"perception.verify_unrefined": False}))
    assert found_off <= 2


@pytest.fixture(scope="module")
def standing_hexprisms(tmp_path_factory):
    """A hexagonal prism part and a simulated capture (default view) of nine standing on an end
    face at seeded random yaws, 46 mm apart."""
    part = get_part(write_example("hexprism", tmp_path_factory.mktemp("hexprism")))
    Ts, _probs = part.stable_poses
    T0 = next(T for T in Ts if abs(T[:3, :3] @ np.array([0.0, 0.0, 1.0]))[2] > 0.99)  # on an end face
    return _grid_capture(part, T0, 0.046, 4)


def test_a_standing_prism_takes_its_yaw_from_its_top_face_outline(standing_hexprisms):
    # The top face of a prism on its end cannot hold its turn for point-to-plane ICP and the
    # sensor loses the side walls: without the outline yaw the same scene's median error is 2.7
    # degrees (pure yaw; issue 20: 3.2-5.4 on a user's prism), with it 1.4
    part, frame, truth = standing_hexprisms
    found, m = _found(part, frame, truth, CFG)
    r = np.degrees([x.r_err for x in m])
    assert found >= 8 and np.median(r) <= 2.0, (found, np.round(r, 2))
    assert np.median([x.t_err for x in m]) < 0.0015
    _found_off, m_off = _found(part, frame, truth, replace(CFG, **{"perception.outline_yaw": False}))
    r_off = np.degrees([x.r_err for x in m_off])
    assert np.median(r_off) > 2.0 and np.median(r_off) > np.median(r) + 1.0, (r_off.round(2), r.round(2))


def _top_face_segment(part, T, rng, erosion=0.0015, spacing=0.0015, sigma=0.0008):
    """Points (world) of the posed part's top face, about ``spacing`` apart at random, its outline
    eroded by ``erosion`` (the sensor's depth-edge band), with axial noise."""
    from scipy.spatial import Delaunay

    R, t = T[:3, :3], T[:3, 3]
    V = np.asarray(part.mesh.vertices) @ R.T + t
    top = V[V[:, 2] > V[:, 2].max() - 1e-6]
    c = top[:, :2].mean(0)
    shrunk = c + (top[:, :2] - c) * (1 - erosion / np.linalg.norm(top[:, :2] - c, axis=1).min())
    xy = c + rng.uniform(-0.03, 0.03, (int((0.06 / spacing) ** 2), 2))
    xy = xy[Delaunay(shrunk).find_simplex(xy) >= 0]
    return np.c_[xy, top[0, 2] + rng.normal(0, sigma, len(xy))]


def test_the_outline_yaw_turns_a_standing_prism_onto_its_outline_only(tmp_path):
    from binpick.perception.pose import PoseEstimator

    cam = np.array([0.05, 0.02, 0.45])
    rng = np.random.default_rng(0)
    hexprism = get_part(write_example("hexprism", tmp_path))
    est = PoseEstimator(hexprism, CFG.perception)
    R0 = hexprism.stable_poses[0][0][:3, :3]  # on its end face
    T = make_pose(rotation_from_euler("z", [0.3]) @ R0, np.array([0.0, 0.0, 0.008]))
    P = _top_face_segment(hexprism, T, rng)
    off = make_pose(rotation_from_euler("z", [np.radians(7.0)])) @ T  # turned as ICP left it
    off[:3, 3] = T[:3, 3]
    Q = est._outline_yaw(off, P, cam)
    assert Q is not None
    assert np.degrees(hexprism.symmetry.rotation_error(Q[:3, :3], T[:3, :3])) < 1.5
    # an elongated outline (a 50 mm hexagonal bar on its side) keeps the turn ICP gave it: its
    # principal axis and sloped faces hold it
    hexbar = get_part(write_example("hexbar", tmp_path))
    T = make_pose(hexbar.stable_poses[0][0][:3, :3], np.array([0.0, 0.0, 0.0104]))
    P = _top_face_segment(hexbar, T, rng)
    assert PoseEstimator(hexbar, CFG.perception)._outline_yaw(T, P, cam) is None
