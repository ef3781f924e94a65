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
