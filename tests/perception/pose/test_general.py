"""The general path on parts that show little: stepped pins standing on their collars, on the
simulated sensor (issue 20: 0 of 9 found before)."""

import numpy as np
import pytest

from binpick.config import Config, replace
from binpick.geometry import make_pose, rotation_from_euler
from binpick.parts import get_part
from binpick.perception.evaluate import detection_counts, match_poses
from binpick.perception.pipeline import Perceiver
from binpick.shapes import write_example

CFG = replace(Config(), **{"perception.max_objects": 9})


@pytest.fixture(scope="module")
def standing_pins(tmp_path_factory):
    """A pin part and a simulated capture (default view) of nine pins standing on their collars."""
    from binpick.sim.cell import build_cell
    from binpick.sim.sensor import SimDepthSensor, default_sensor_pose

    part = get_part(write_example("pin", tmp_path_factory.mktemp("pin")))
    rng = np.random.default_rng(0)
    T0 = part.stable_poses[0][0]
    poses = []
    for k in range(9):
        r, c = divmod(k, 3)
        T = make_pose(rotation_from_euler("z", [rng.uniform(0, 2 * np.pi)])) @ T0
        T[:2, 3] += [(c - 1) * 0.048, (r - 1) * 0.048]
        poses.append(T)
    cell = build_cell(CFG, part, np.asarray(poses))
    sensor = SimDepthSensor(cell.model, cell.data, CFG, np.random.default_rng(0))
    frame = sensor.capture(cell.move_sensor(default_sensor_pose(CFG)))
    return part, frame, poses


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
    from binpick.sim.cell import build_cell
    from binpick.sim.sensor import SimDepthSensor, default_sensor_pose

    part = get_part(write_example("hexprism", tmp_path_factory.mktemp("hexprism")))
    rng = np.random.default_rng(4)
    Ts, _probs = part.stable_poses
    T0 = next(T for T in Ts if abs(T[:3, :3] @ np.array([0.0, 0.0, 1.0]))[2] > 0.99)  # on an end face
    poses = []
    for k in range(9):
        r, c = divmod(k, 3)
        T = make_pose(rotation_from_euler("z", [rng.uniform(0, 2 * np.pi)])) @ T0
        T[:2, 3] += [(c - 1) * 0.046, (r - 1) * 0.046]
        poses.append(T)
    cell = build_cell(CFG, part, np.asarray(poses))
    sensor = SimDepthSensor(cell.model, cell.data, CFG, np.random.default_rng(4))
    frame = sensor.capture(cell.move_sensor(default_sensor_pose(CFG)))
    return part, frame, poses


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


def test_the_outline_yaw_leaves_a_turn_that_the_side_faces_hold(tmp_path):
    # a prism on its end shows ICP nothing but its top face; a long hexagonal bar on its side shows
    # two sloped faces that hold its turn better than the outline does (0.29 -> 0.59 deg median)
    from binpick.perception.pose import PoseEstimator
    from binpick.perception.pose.general import OUTLINE_HOLD_RATIO

    cam = np.array([0.05, 0.02, 0.45])
    holds = {}
    for name in ("hexprism", "hexbar"):
        part = get_part(write_example(name, tmp_path))
        est = PoseEstimator(part, CFG.perception)
        R = part.stable_poses[0][0][:3, :3]  # the most probable: on its end, on its side
        holds[name] = est._turn_hold(R, cam, np.array([0.0, 0.0, 1.0]))
        T = make_pose(R, np.array([0.0, 0.0, 0.01]))
        P = np.random.default_rng(0).normal(0, 0.01, (200, 3))
        if name == "hexbar":
            assert est._outline_yaw(T, P, cam) is None
    assert holds["hexprism"] < 0.05 and holds["hexbar"] > OUTLINE_HOLD_RATIO, holds
