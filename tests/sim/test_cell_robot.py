"""The cell uses the robot: the sensor pose comes from the right arm, reach from the left arm's IK."""

import numpy as np

from binpick.config import Config
from binpick.geometry import look_at, make_pose
from binpick.parts import get_part
from binpick.sim.cell import build_cell
from binpick.sim.execute import execute
from binpick.sim.sensor import default_sensor_pose
from binpick.types import GraspCommand


def _cell():
    cfg = Config()
    part = get_part("rect")
    return build_cell(cfg, part, make_pose(t=[0.0, 0.0, 0.01])[None])


def test_sensor_pose_comes_from_the_right_arm():
    cell = _cell()
    T_want = default_sensor_pose(cell.cfg)
    T = cell.move_sensor(T_want)
    assert T is not None and cell.q_right is not None
    np.testing.assert_allclose(T, cell.robot.sensor_pose(cell.q_right), atol=1e-12)
    # the same viewpoint and optical axis (the image may be rolled about it)
    assert np.linalg.norm(T[:3, 3] - T_want[:3, 3]) < 1e-3
    assert np.dot(T[:3, 2], T_want[:3, 2]) > np.cos(np.radians(0.5))


def test_unreachable_sensor_pose_is_none():
    cell = _cell()
    assert cell.move_sensor(look_at([2.5, 0.0, 1.0], [0.0, 0.0, 0.0])) is None


def test_unreachable_grasp_is_not_attempted():
    cell = _cell()
    R_down = np.diag([1.0, -1.0, -1.0])  # tool z pointing down
    far = GraspCommand(make_pose(R_down, [1.5, 0.0, 0.01]), opening=0.04)
    out = execute(cell, far)
    assert not out.valid and not out.success and "reachable" in out.reason
    # the same grasp over the part is reachable and executed by physics
    near = GraspCommand(make_pose(R_down @ np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]).T,
                                  [0.0, 0.0, 0.005]), opening=0.045)
    res = execute(cell, near)
    assert res.valid and res.reason != "" and "reachable" not in res.reason
