"""Grasps in the robot's base frame: bin -> base -> bin round trip, joints that reach the stated poses."""

from __future__ import annotations

import numpy as np
import pytest

from binpick.config import load_config
from binpick.errors import KinematicsError
from binpick.robot import RobotModel
from binpick.robot.frames import grasp_from_base, grasp_in_base
from binpick.robot.reach import floor_grasp_grid


@pytest.mark.parametrize("overrides", [
    {},
    {"robot.model": "ur5e", "bin.pose_in_base": [0.55, 0.02, 0.01, 0.0, 0.0, 0.0998, 0.995]},
], ids=["hironx", "ur5e"])
def test_base_frame_round_trip_and_joints(overrides: dict[str, object]) -> None:
    cfg = load_config(**{**overrides, "robot.ik_table_size": 3000})
    robot = RobotModel.from_config(cfg)
    d = cfg.hand.approach_distance
    T_all = floor_grasp_grid(cfg, nx=3, ny=2, n_yaw=2, height=0.02)
    reached = 0
    for T in T_all:
        g = grasp_in_base(robot, T, 0.04, d)
        Tb = np.array(g["tcp"]["matrix"])
        back = grasp_from_base(robot, g["tcp"])
        # the same grasp: itself, or turned 180 deg about the approach axis when only that is feasible
        want = T @ np.diag([-1.0, -1.0, 1.0, 1.0]) if g["turned_180"] else T
        assert np.allclose(back, want, atol=1e-6)
        x, q = np.array(g["tcp"]["position"]), np.array(g["tcp"]["quat_xyzw"])
        assert np.allclose(grasp_from_base(robot, [*x, *q]), want, atol=1e-6)
        assert np.allclose(np.array(g["pre_grasp"]["matrix"])[:3, 3], Tb[:3, 3] - d * Tb[:3, 2], atol=1e-6)
        if g["joints"] is not None:
            reached += 1
            fk = robot.T_base_world @ robot.fk("left", np.array(g["joints"]))
            assert np.abs(fk[:3, 3] - Tb[:3, 3]).max() < 2 * cfg.robot.ik_tolerance
            assert np.abs(fk[:3, :3] - Tb[:3, :3]).max() < 2 * cfg.robot.ik_rot_tolerance
            assert g["joints_pre_grasp"] is not None
            fa = robot.T_base_world @ robot.fk("left", np.array(g["joints_pre_grasp"]))
            assert np.abs(fa[:3, 3] - np.array(g["pre_grasp"]["position"])).max() < 2 * cfg.robot.ik_tolerance
    assert reached >= len(T_all) - 2
    assert g["frame"] == robot.description.base_link and len(g["joint_names"]) == 6


def test_grasp_from_base_refuses_non_rigid() -> None:
    robot = RobotModel.from_config(load_config(**{"robot.ik_table_size": 500}))
    with pytest.raises(KinematicsError, match="not a rigid transform"):
        grasp_from_base(robot, np.diag([1.0, 2.0, 1.0, 1.0]))
